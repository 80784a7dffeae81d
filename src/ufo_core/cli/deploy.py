"""`ufo deploy`: run an export through the deploy runtime's node graph against a robot backend (docs/deploy.md).

Stopping: SIGINT (Ctrl-C) and SIGTERM always e-stop the robot, then stop the nodes (the robot node damps as
it ends); a second one forces the exit after damping, without waiting for slow nodes. A node that ends, or a
lost robot, ends the run with exit code 1; a signal with 128 + its number.
"""

from __future__ import annotations

import signal
import sys
import time
from pathlib import Path
from typing import Any

import typer
from rich.markup import escape

from ufo_core.cli.common import console, friendly

MODEL_FILE = "robot_model.npz"


class _Forced(Exception):
    """A second stop signal: exit now (the nodes still damp, they are not waited for)."""


def _line(statuses: dict[str, dict], now: float) -> str:
    """The status line: per node its mode, counted input rate, p99 gap, latency, processing time, faults (the
    robot's by name), and the Unitree writer's counted command rate, p99 gap and share of damping commands.
    Every text a node sent is escaped: a status message must not be able to inject markup."""
    parts = []
    for name in ("source", "encoder", "policy", "robot", *(["dds-sim"] if "dds-sim" in statuses else [])):
        s = statuses.get(name)
        if s is None or now - s["received"] > 2.0:
            parts.append(f"[red]{name} silent[/]")
            continue
        mode = f" {escape(str(s['mode']))}" if "mode" in s else ""
        lat = s.get("latency_ms") if isinstance(s.get("latency_ms"), dict) else {}
        gap = f" p99 gap {s['gap_p99_ms']:.0f} ms" if isinstance(s.get("gap_p99_ms"), int | float) else ""
        faults = sum(s["faults"].values())
        backend = s.get("backend") if isinstance(s.get("backend"), dict) else {}
        lowcmd = ""
        if isinstance(backend.get("lowcmd_hz"), int | float):
            gaps = backend.get("lowcmd_gap_ms") if isinstance(backend.get("lowcmd_gap_ms"), dict) else {}
            lowcmd = (f" lowcmd {backend['lowcmd_hz']:.0f} Hz p99 gap {gaps.get('p99', 0):.1f} ms "
                      f"damping {100 * backend.get('lowcmd_damping', 0):.0f} %")
        named = ""
        if name == "robot" and faults:
            top = sorted(s["faults"].items(), key=lambda kv: -kv[1])[:2]
            named = " (" + ", ".join(f"{escape(k)} ×{n}" for k, n in top) + ")"
        parts.append(f"{name}{mode} {s.get('rate_hz', 0):.0f} Hz{gap} {lat.get('p50', 0):.1f}/{lat.get('p99', 0):.1f} "
                     f"ms proc {s['proc_ms']['p50']:.1f} ms{lowcmd}"
                     + (f" [yellow]{faults} faults{named}[/]" if faults else ""))
    return " │ ".join(parts)


@friendly
def deploy(
    export: Path = typer.Option(..., "--export", help="Export folder (written by `ufo export`)."),
    target: str = typer.Option("sim", "--target", help="What is driven: sim (MuJoCo in real time) or unitree (a "
                                                       "G1 over DDS; needs `pip install 'ufo\\[unitree]'`)."),
    transport: str = typer.Option("direct", "--transport", help="For --target sim: direct (in the robot node) or "
                                                                "dds (a sim robot behind Unitree's DDS interface "
                                                                "on loopback, driven by the unitree backend)."),
    interface: str = typer.Option(None, "--interface", help="unitree: the network interface on the robot's "
                                                            "network (e.g. enp2s0); sim over DDS: loopback."),
    dds_domain: int = typer.Option(0, "--dds-domain", help="DDS domain id (Unitree's robots use 0)."),
    source: str = typer.Option(..., "--source", help="file:MOTION or goal:POSES (a motion file as training reads "
                                                     "it: .csv, .npz, .pkl; docs/deploy.md) or teleop:ADDRESS (a "
                                                     "ZeroMQ endpoint publishing FRAME messages)."),
    robot_model: Path = typer.Option(None, "--robot-model", help=f"Deploy model bundle (default: EXPORT/{MODEL_FILE}"
                                                                 "; written from the robot spec when missing)."),
    write_model: bool = typer.Option(False, "--write-model", help="(Re)write the deploy model bundle from the "
                                                                  "robot spec (needs the full ufo install)."),
    duration: float = typer.Option(0.0, "--duration", help="Stop after this many seconds of RUN, counted from the "
                                                           "first policy command the robot runs (0: until q or "
                                                           "Ctrl-C)."),
    lockstep: bool = typer.Option(False, "--lockstep", help="Deterministic lockstep instead of real time."),
    base_port: int = typer.Option(5760, "--base-port", help="First of six consecutive TCP ports on 127.0.0.1."),
    timeout_ms: float = typer.Option(100.0, "--timeout-ms", help="Watchdog timeout of every link."),
    max_target_step: float = typer.Option(0.5, "--max-target-step", help="Rate limit: largest change of a joint "
                                                                         "target between two commands in RUN "
                                                                         "(rad)."),
    limit_margin: float = typer.Option(0.0, "--limit-margin", help="Targets are clamped to the joint range ± this "
                                                                   "(rad)."),
    no_clamp: bool = typer.Option(False, "--no-clamp", help="Send targets beyond the joint range (up to the "
                                                            "policy's reach) unclamped, as training does."),
    ramp_s: float = typer.Option(2.0, "--ramp-s", help="Seconds to ramp from the measured pose onto a target "
                                                       "(start-up, the first command, recovery from damping)."),
    robot_lost_s: float = typer.Option(2.0, "--robot-lost-s", help="A robot state silent this long e-stops the "
                                                                   "robot and ends the run (exit code 1)."),
    control_key_file: Path = typer.Option(None, "--control-key-file", help="Key that signs release and push "
                                                                           "messages (hex; written when missing). "
                                                                           "Default: a fresh key per run."),
    control_host: str = typer.Option(None, "--control-host", help="Bind the control (e-stop) port on this address "
                                                                  "too (e.g. 0.0.0.0), for an e-stop from another "
                                                                  "machine; needs --control-key-file."),
    fps: float = typer.Option(None, "--fps", help="Frame rate of a motion file that states none (a CSV without "
                                                  "time column); refused if the file states another."),
    goal_hold: float = typer.Option(3.0, "--goal-hold", help="Seconds each goal pose is held."),
    loop: bool = typer.Option(False, "--loop", help="Loop the motion file instead of holding its last frame."),
) -> None:
    """Drive the robot with an exported policy: source → encoder → policy → robot nodes, one process each,
    talking over ZeroMQ. Keys: space or e = e-stop, r = release, q = e-stop and quit. Ctrl-C = e-stop and quit."""
    from ufo_core.deploy import control
    from ufo_core.deploy.contract import CONTRACT_FILE, Contract
    from ufo_core.deploy.keyboard import Keyboard
    from ufo_core.deploy.node import Graph, Timing
    from ufo_core.deploy.runtime import DeployConfig, Runtime, Supervisor, build_nodes
    from ufo_core.deploy.safety import check_option
    from ufo_core.errors import UfoError

    check_option("duration", duration, inclusive=True)
    check_option("timeout_ms", timeout_ms, high=10_000.0)
    if not 1024 <= base_port <= 65535 - 6:
        raise UfoError(f"--base-port {base_port}: use a port from 1024 to {65535 - 6} (six consecutive ports)")
    if control_host and control_key_file is None:
        raise UfoError("--control-host exposes the control port: give --control-key-file too, so that only "
                       "holders of the key can release or push")
    if target == "unitree" or transport == "dds":
        try:
            import cyclonedds  # noqa: F401
        except ImportError:
            raise UfoError(f"--target {target} --transport {transport} speaks DDS and needs cyclonedds: "
                           "pip install 'ufo[unitree]'") from None
    contract = Contract.read(export / CONTRACT_FILE)
    model = robot_model or export / MODEL_FILE
    if write_model or not model.is_file():
        from ufo_core.deploy.prepare import write_deploy_model

        write_deploy_model(contract, model)
        console.print(f"wrote the deploy model of robot '{contract.robot.name}' → {model}")
    key = control.read_key(control_key_file) if control_key_file else control.new_key()
    cfg = DeployConfig(export=export, model=model, source=source,
                       graph=Graph.tcp(base_port=base_port, control_host=control_host),
                       timing=Timing(timeout_s=timeout_ms / 1000, max_age_s=timeout_ms / 2000, lockstep=lockstep,
                                     robot_lost_s=robot_lost_s),
                       max_step=max_target_step, limit_margin=limit_margin, clamp=not no_clamp, ramp_s=ramp_s,
                       fps=fps, goal_hold_s=goal_hold, loop=loop, target=target, transport=transport,
                       dds_domain=dds_domain, dds_interface=interface, control_key=key)
    signals: list[str] = []

    def on_signal(signum: int, frame: Any) -> None:
        signals.append(signal.Signals(signum).name)
        if len(signals) > 1:
            raise _Forced

    nodes = build_nodes(cfg)
    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    supervisor = Supervisor(cfg.graph, key)
    keyboard = Keyboard(sys.stdin.fileno(), supervisor.send) if sys.stdin.isatty() else None
    runtime = Runtime(nodes, processes=True)
    code, ended = 0, []
    try:
        code, ended = _run(runtime, supervisor, keyboard, signals, duration)
    except _Forced:
        code = 128 + signal.Signals[signals[0]].value
        console.print("[red]forced exit: the nodes damp as they end[/]")
    finally:
        try:
            if code or signals:
                supervisor.send("estop", by=signals[0] if signals else "a fault")
            runtime.stop(timeout_s=0.5 if len(signals) > 1 else 3.0)
        except _Forced:
            runtime.stop(timeout_s=0.5)
        for s, handler in previous.items():
            signal.signal(s, handler)
        if keyboard:
            keyboard.close()
        supervisor.close()
    for name, status in supervisor.statuses.items():
        if status["faults"]:
            console.print(f"{name} faults: {escape(str(status['faults']))}")
    for line in ended:
        console.print(f"[red]node ended: {escape(line)}[/]")
    if code:
        raise typer.Exit(code)


def _run(runtime: Any, supervisor: Any, keyboard: Any, signals: list[str], duration: float) -> tuple[int, list[str]]:
    """Start the graph and show the status line until a stop: (exit code, 'node: why' of nodes that ended)."""
    import signal as sig

    from rich.live import Live

    from ufo_core.deploy.runtime import StartupError

    try:
        runtime.start(cancel=lambda: signals[0] if signals else None)
    except StartupError:
        if not signals:
            raise
        return 128 + sig.Signals[signals[0]].value, []
    running_since = None
    with Live(console=console, refresh_per_second=4, transient=False) as live:
        while not signals and not (keyboard and keyboard.quit):
            statuses = supervisor.poll(0.1)
            if keyboard:
                keyboard.poll()
            now = time.monotonic()
            if running_since is None and statuses.get("robot", {}).get("mode") == "RUN":
                running_since = now
            if duration and running_since is not None and now - running_since > duration:
                break
            live.update(_line(statuses, now))
            if runtime.dead():
                return 1, runtime.ended()
    return (128 + sig.Signals[signals[0]].value if signals else 0), []
