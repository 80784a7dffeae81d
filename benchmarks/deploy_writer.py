"""Benchmark: the `unitree` backend's 500 Hz `rt/lowcmd` writer on this machine, with and without extra load.

The DDS sim robot runs in its own process (a runtime of one node, on a private loopback domain); the backend
runs in this process, its writer thread sending at 500 Hz against a monotonic deadline schedule, and a thread
here hands it a new target at 50 Hz as the robot node does. For each of --loads (number of extra processes
spinning on the CPU beside it) it runs --seconds and reports, from the backend's own send times: commands
counted per second (not 1/median gap), the p50/p99/max gap between them and the share of damping commands;
and from the sim robot (the writer's DDS source timestamps of the commands it accepted): the counted rate and
the gap percentiles it saw. The machine's load average before each run is recorded beside it.

    python benchmarks/deploy_writer.py --export EXPORT --robot-model robot_model.npz --loads 0 2 4
"""

from __future__ import annotations

import argparse
import functools
import json
import multiprocessing
import os
import random
import threading
import time
from pathlib import Path

import numpy as np

from ufo_core.deploy.contract import CONTRACT_FILE, Contract
from ufo_core.deploy.dds import LOOPBACK
from ufo_core.deploy.dds_sim import DdsSimRobot
from ufo_core.deploy.node import Graph, Timing
from ufo_core.deploy.robot_model import DeployModel
from ufo_core.deploy.runtime import Runtime, Supervisor
from ufo_core.deploy.sim_robot import SimRobot
from ufo_core.deploy.unitree import UnitreeBackend, UnitreeSettings


def spin(stop: multiprocessing.synchronize.Event) -> None:
    while not stop.is_set():
        pass


def measure(contract: Contract, export: Path, model: Path, seconds: float, load: int) -> dict:
    domain = random.randint(150, 230)
    graph = Graph.tcp(base_port=random.randint(20000, 60000))
    sim = DdsSimRobot(graph, Timing(), functools.partial(SimRobot.open, model, export / CONTRACT_FILE),
                      domain_id=domain, interface=LOOPBACK)
    ctx = multiprocessing.get_context("spawn")
    stop = ctx.Event()
    spinners = [ctx.Process(target=spin, args=(stop,), daemon=True) for _ in range(load)]
    load_avg = os.getloadavg()[0]
    supervisor = Supervisor(graph, os.urandom(32))
    runtime = Runtime([sim], processes=True)
    runtime.start()
    backend = UnitreeBackend(contract, UnitreeSettings(domain_id=domain, interface=LOOPBACK, timeout_s=0.1,
                                                       state_timeout_s=30.0,
                                                       motor_order=DeployModel(model, contract).motor_order))
    for p in spinners:
        p.start()
    feeding = threading.Event()
    default = np.asarray(contract.robot.default_pos)

    def feed() -> None:  # the robot node's part: a fresh target at the policy's rate
        deadline = time.monotonic()
        while not feeding.is_set():
            deadline += 0.02
            time.sleep(max(0.0, deadline - time.monotonic()))
            backend.command(default)

    feeder = threading.Thread(target=feed, daemon=True)
    feeder.start()
    try:
        time.sleep(1.0)  # settle
        sent0, t0 = backend.sent, time.monotonic()
        windows = []
        end = t0 + seconds
        while time.monotonic() < end:
            time.sleep(1.0)
            windows.append(backend.status())
        sent1, t1 = backend.sent, time.monotonic()
        sim_status = None
        deadline = time.monotonic() + 3.0
        while sim_status is None and time.monotonic() < deadline:
            sim_status = supervisor.poll(0.1).get("dds-sim")
    finally:
        feeding.set()
        feeder.join(1.0)
        stop.set()
        for p in spinners:
            p.join(2.0)
        backend.close()
        runtime.stop()
        supervisor.close()
    return {"extra_load_processes": load, "load_average_before": load_avg, "seconds": t1 - t0,
            "writer": {"commands_per_s": (sent1 - sent0) / (t1 - t0),
                       "counted_hz_per_window": [w["lowcmd_hz"] for w in windows],
                       "gap_p99_ms_worst_window": max(w["lowcmd_gap_ms"]["p99"] for w in windows),
                       "gap_max_ms_worst_window": max(w["lowcmd_gap_ms"]["max"] for w in windows),
                       "damping_share": max(w["lowcmd_damping"] for w in windows)},
            "sim_robot": None if sim_status is None else {"gap_ms": sim_status["gap_ms"],
                                                          "accepted": sim_status["commands"]["accepted"]}}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--export", type=Path, required=True)
    ap.add_argument("--robot-model", type=Path, required=True)
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--loads", type=int, nargs="+", default=[0, 2])
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args()
    contract = Contract.read(args.export / CONTRACT_FILE)
    rows = [measure(contract, args.export, args.robot_model, args.seconds, load) for load in args.loads]
    result = {"cpus": os.cpu_count(), "rows": rows}
    print(json.dumps(result, indent=1))
    if args.out:
        args.out.write_text(json.dumps(result, indent=1) + "\n")


if __name__ == "__main__":
    main()
