"""`ufo export`: a trained run's networks and deploy contract, ready for a robot (docs/deploy.md)."""

from __future__ import annotations

from pathlib import Path

import typer

from ufo_core.cli.common import console, friendly


@friendly
def export(
    run: Path = typer.Argument(..., help="Run folder (its latest checkpoint) or a checkpoint folder."),
    out: Path = typer.Option(None, "--out", help="Export folder (default: <run>/export/step_<N>)."),
    checkpoint: str = typer.Option(None, "--checkpoint", help="A checkpoint of RUN by folder name, e.g. "
                                                              "step_000000000512 (default: the latest)."),
) -> None:
    """Export a trained run for deployment: ONNX policy (observations and z → action, normalizer inside),
    ONNX encoder (a state's observations → z), safetensors weights, and the deploy contract in contract.json
    and in each ONNX file's metadata. The ONNX networks are checked against torch before the command ends."""
    from ufo_core.export.run import export_run

    folder, contract = export_run(run, out=out, checkpoint=checkpoint)
    inputs = lambda net: ", ".join(f"{p.name}[{p.dim}]" for p in net.inputs)  # noqa: E731
    console.print(f"exported {contract.source.algo} on {contract.robot.name} at {contract.source.env_steps:,} env "
                  f"steps ({contract.source.checkpoint}) → {folder}")
    console.print(f"  policy  ({inputs(contract.policy)}) → action[{contract.policy.output.dim}]")
    if contract.encoder is not None:
        console.print(f"  encoder ({inputs(contract.encoder)}) → z[{contract.encoder.output.dim}], "
                      f"{contract.latent.geometry} latent")
    console.print(f"  {len(contract.robot.joint_names)} joints at {contract.control.control_hz:g} Hz; ONNX opset "
                  f"{contract.onnx_opset}; verified against torch")
