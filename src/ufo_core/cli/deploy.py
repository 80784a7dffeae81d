"""`ufo deploy`: run an export through the deploy runtime's node graph against a robot backend (docs/deploy.md)."""

from __future__ import annotations

import sys
import time
from pathlib import Path

import typer

from ufo_core.cli.common import console, friendly

MODEL_FILE = "robot_model.npz"


def _line(statuses: dict[str, dict], now: float) -> str:
    parts = []
    for name in ("source", "encoder", "policy", "robot", *(["dds-sim"] if "dds-sim" in statuses else [])):
        s = statuses.get(name)
        if s is None or now - s["received"] > 2.0:
            parts.append(f"[red]{name} silent[/]")
            continue
        mode = f" {s['mode']}" if "mode" in s else ""
        lat = s.get("latency_ms", {})
        faults = sum(s["faults"].values())
        lowcmd = s.get("backend", {}).get("lowcmd_hz")
        parts.append(f"{name}{mode} {s.get('rate_hz', 0):.0f} Hz {lat.get('p50', 0):.1f}/{lat.get('p99', 0):.1f} ms "
                     f"proc {s['proc_ms']['p50']:.1f} ms" + (f" lowcmd {lowcmd:.0f} Hz" if lowcmd is not None else "")
                     + (f" [yellow]{faults} faults[/]" if faults else ""))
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
    duration: float = typer.Option(0.0, "--duration", help="Stop after this many seconds (0: until q or Ctrl-C)."),
    lockstep: bool = typer.Option(False, "--lockstep", help="Deterministic lockstep instead of real time."),
    base_port: int = typer.Option(5760, "--base-port", help="First of six consecutive TCP ports on 127.0.0.1."),
    timeout_ms: float = typer.Option(100.0, "--timeout-ms", help="Watchdog timeout of every link."),
    max_target_step: float = typer.Option(0.5, "--max-target-step", help="Rate limit: largest change of a joint "
                                                                         "target between two commands (rad)."),
    limit_margin: float = typer.Option(None, "--limit-margin", help="Accept targets only within the joint range "
                                                                    "± this (rad; default: the policy's reach)."),
    fps: float = typer.Option(None, "--fps", help="Frame rate of a motion file that states none (a CSV without "
                                                  "time column); refused if the file states another."),
    goal_hold: float = typer.Option(3.0, "--goal-hold", help="Seconds each goal pose is held."),
    loop: bool = typer.Option(False, "--loop", help="Loop the motion file instead of holding its last frame."),
) -> None:
    """Drive the robot with an exported policy: source → encoder → policy → robot nodes, one process each,
    talking over ZeroMQ. Keys: space or e = e-stop, r = release, q = e-stop and quit."""
    from ufo_core.deploy.contract import CONTRACT_FILE, Contract
    from ufo_core.deploy.keyboard import Keyboard
    from ufo_core.deploy.node import Graph, Timing
    from ufo_core.deploy.runtime import DeployConfig, Runtime, Supervisor, build_nodes
    from ufo_core.errors import UfoError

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
    cfg = DeployConfig(export=export, model=model, source=source, graph=Graph.tcp(base_port=base_port),
                       timing=Timing(timeout_s=timeout_ms / 1000, max_age_s=timeout_ms / 2000, lockstep=lockstep),
                       max_step=max_target_step, limit_margin=limit_margin, fps=fps, goal_hold_s=goal_hold, loop=loop,
                       target=target, transport=transport, dds_domain=dds_domain, dds_interface=interface)
    nodes = build_nodes(cfg)
    supervisor = Supervisor(cfg.graph)
    keyboard = Keyboard(sys.stdin.fileno(), supervisor.send) if sys.stdin.isatty() else None
    runtime = Runtime(nodes, processes=True)
    from rich.live import Live

    start = time.monotonic()
    try:
        runtime.start()
    except UfoError:
        supervisor.close()
        if keyboard:
            keyboard.close()
        raise
    try:
        with Live(console=console, refresh_per_second=4, transient=False) as live:
            while not (keyboard and keyboard.quit) and not (duration and time.monotonic() - start > duration):
                statuses = supervisor.poll(0.1)
                if keyboard:
                    keyboard.poll()
                live.update(_line(statuses, time.monotonic()))
                if runtime.dead():
                    console.print(f"[red]node process ended: {', '.join(runtime.dead())}[/]")
                    break
    except KeyboardInterrupt:
        supervisor.send("estop", by="Ctrl-C")
    finally:
        runtime.stop()
        if keyboard:
            keyboard.close()
        supervisor.close()
    for name, status in supervisor.statuses.items():
        if status["faults"]:
            console.print(f"{name} faults: {status['faults']}")
