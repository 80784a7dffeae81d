"""Exporting a trained agent for deployment (`ufo export`): ONNX policy and encoder, safetensors weights and
the deploy contract (`ufo_core.deploy.contract`). `modules`: the networks as exported; `layout`: the
environment's observation layout in contract terms; `writer`: the export folder; `run`: a trained run's export.
"""
