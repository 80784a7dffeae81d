"""Zero-shot evaluation: task states, reward functions, metrics, goal poses, and the suites that roll a
trained agent out on them."""
