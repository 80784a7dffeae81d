"""The deploy side of ufo: what runs an exported policy on a robot (or a simulated one).

Everything in this package but `prepare` imports neither torch nor training code (only the standard library,
numpy, ONNX Runtime, pyzmq, MuJoCo and ufo's error and format-version modules), so that it installs and runs on
a robot's computer. `contract` reads and checks an export's deploy contract; `onnx_policy` loads the exported
networks; `runtime` assembles the node graph of `ufo deploy` (`source`, `encoder_node`, `policy_node`,
`robot_node` with `sim_robot`), which talk in the `wire` format over `link`s, checked by `safety`. The
`unitree` backend (`unitree`, `unitree_hg`, `dds`) and the DDS-speaking sim robot (`dds_sim`) also need
cyclonedds (the `ufo[unitree]` extra), imported only when a DDS target is asked for.
"""
