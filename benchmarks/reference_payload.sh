#!/usr/bin/env bash
# Build .gpu-ref/ (ignored by git): what running the reference's (Roboparty/UFO) FB training needs on the offline
# GPU machine and its image lacks, in parts of at most BUDGET_MB (48) MB, each carried by its own call.
#   contents: the CPython 3.12 manylinux x86_64 wheels of its training path's import closure at its locked
#   versions (mjlab 1.4.0, mujoco 3.8.1, mujoco-warp 3.8.1, warp-lang 1.14.0, hydra-core 1.3.2 / omegaconf 2.3.0 /
#   antlr4 4.9.3 (built here from its sdist, pure Python), ...; tensordict 0.15.7, pure Python, needs torch >= 2.11),
#   warp's 291 MB warp.so xz-compressed and split in two (warp-clang.so, its CPU-kernel compiler, is left out: the
#   GPU run compiles for CUDA only), mjlab without its asset_zoo meshes (the reference uses its own G1 MJCF), the
#   reference's source tree (REF_CHECKOUT, minus assets/ and cache/) as tar.xz, the LAFAN1 G1 CSVs as tar.xz (the
#   reference's own manifest builder converts them into its ufo_pkl on the GPU machine, as here), a sitecustomize
#   (module stubs, preset overrides, two logged quantities: see its docstring) and setup.sh. With OURS_EXTRAS=1
#   (default) also ours' stripped G1 model and slim POT (1.6 MB), so that ours needs ../shared/tools/gpu-payload
#   (.gpu/a, .gpu/b) and no .gpu-lite; the same LAFAN1 CSVs serve both (setup.sh links /tmp/ufo-gpu/lafan1_g1).
#   The reference's code and the LAFAN1-derived data (CC BY-NC(-ND)) live only in this ignored folder.
# Usage, from the project root:   bash benchmarks/reference_payload.sh REF_CHECKOUT
#   REF_CHECKOUT: an extracted checkout of Roboparty/UFO (e.g. git archive 64c4a47b0a7d40effce0a08dff46e1f2ba6fe287)
# On the GPU machine, one call per part, in order; each copies its part to /tmp/ufo-ref-gpu, the last (the part
# holding setup.sh, printed at the end) installs everything:
#   carry [".gpu-ref/a"]: mkdir -p /tmp/ufo-ref-gpu && cp -r .gpu-ref/a /tmp/ufo-ref-gpu/
#   carry [".gpu-ref/b"]: cp -r .gpu-ref/b /tmp/ufo-ref-gpu/
#   carry [".gpu-ref/c"]: bash .gpu-ref/c/setup.sh     (copies c itself, checks every part's sha256, installs)
# setup.sh installs into /tmp/refsite and /tmp/ufo-ref-gpu/{src,data} (plus ours' model and POT, see above);
# benchmarks/side_by_side.sh then runs the reference (PART=ref) in the same or a later call on that warm machine.
#
# CPU_SITE=DIR bash benchmarks/reference_payload.sh REF_CHECKOUT  instead installs the same pinned packages for
# this machine's Python (warp-clang.so kept: warp runs on the CPU here) into DIR, with --no-deps, plus those the
# GPU image has and the dev venv lacks; no .gpu-ref is built. For checking the reference's training here.
set -euo pipefail
[ $# -ge 1 ] || { echo "usage: bash benchmarks/reference_payload.sh REF_CHECKOUT" >&2; exit 2; }
ref=$(cd "$1" && pwd)
[ -f "$ref/humanoidverse/train.py" ] || { echo "$ref is not a Roboparty/UFO checkout (no humanoidverse/train.py)" >&2; exit 2; }
[ -d .git ] || { echo "run from the project root (a git checkout)" >&2; exit 2; }
shared=${UFO_SHARED:-../shared}
lafan=$(cd "${LAFAN:-$shared/data/motions/lafan1_g1}" && pwd)
BUDGET_MB=${BUDGET_MB:-48}
PY=${PYTHON:-$( [ -x .venv/bin/python ] && echo .venv/bin/python || echo python3)}
root=$(pwd)
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT

# The reference's training-path imports (read, then run here): its lock's versions where it pins one; for what
# both the lock and the dev venv have, the versions this was checked with on the CPU (pydantic, gymnasium).
# The GPU image already has torch 2.11, numpy, scipy, pandas, h5py, lxml, joblib, rich, tqdm, safetensors, pyyaml,
# packaging, cloudpickle, pillow, imageio, requests, absl-py, etils, typing-extensions.
WARP=warp-lang==1.14.0
MJLAB=mjlab==1.4.0
PINNED="mujoco==3.8.1 mujoco-warp==3.8.1 hydra-core==1.3.2 omegaconf==2.3.0 easydict==1.13 loguru==0.7.3
  termcolor==3.1.0 tyro==1.0.15 docstring-parser==0.18.0 typeguard==4.7.0 trimesh==4.12.2 prettytable==3.19.0
  wcwidth==0.9.6 tensordict==0.15.7 pyvers==0.2.3 viser==1.1.1 mjviser==0.0.14 msgspec==0.23.0 websockets==16.1.1
  zstandard==0.26.0 pot==0.9.5 gymnasium==1.4.0 farama-notifications==0.0.6 pydantic==2.14.4 pydantic-core==2.50.5
  annotated-types==0.8.0 typing-inspection==0.4.5 glfw==2.11.1 pyopengl==4.0.0"
ANTLR=antlr4-python3-runtime==4.9.3  # sdist only on PyPI: built into a py3-none-any wheel here
# in the GPU image, not in the dev venv: needed for the CPU check only
CPU_EXTRA="joblib==1.6.0 lxml==6.2.1 h5py==3.16.0 pandas==3.1.2 tqdm==4.70.2"

dl312() {
  "$PY" -m pip download -q --no-deps --only-binary=:all: --python-version 3.12 --implementation cp \
    --platform manylinux_2_28_x86_64 --platform manylinux_2_27_x86_64 --platform manylinux_2_17_x86_64 \
    --platform manylinux2014_x86_64 --platform manylinux1_x86_64 -d "$1" "$2" 2>&1 | grep -v '^WARNING' || true
}
dlhost() { "$PY" -m pip download -q --no-deps --only-binary=:all: -d "$1" "$2" 2>&1 | grep -v '^WARNING' || true; }
antlr_wheel() {
  mkdir -p "$work/sdist"
  "$PY" -m pip download -q --no-deps --no-binary=:all: -d "$work/sdist" "$ANTLR" 2>&1 | grep -v '^WARNING' || true
  "$PY" -m pip wheel -q --no-deps --no-build-isolation -w "$1" "$work"/sdist/antlr4*.tar.gz 2>&1 | grep -v '^WARNING' || true
}
write_sitecustomize() {
  cat > "$1" <<'SITE'
"""Runtime shims for running the reference (Roboparty/UFO) training from a site folder; written by ufo's
benchmarks/reference_payload.sh. None of the reference's code is in here.

1. Stubs for modules its training path imports at module level but never uses, when they are not installed:
   open3d and numpy-stl (mesh loading, only with robot.motion.has_mesh, False for G1), wandb (only with
   --use-wandb), mediapy and imageio-ffmpeg (videos, off in training; mjlab's __init__ calls
   mediapy.set_ffmpeg(imageio_ffmpeg.get_ffmpeg_exe()), which the stubs make a no-op). Any other attribute of a
   stub raises AttributeError (so hasattr() probes, e.g. torch.compile's, see it as absent).
   UFO_REF_STUB_ALL=1 stubs them even where installed (to check here what the GPU image will do).
2. Overrides of its FB preset that its CLI does not expose, from the environment (each printed once):
   UFO_REF_AGENT_SET    "a.b.c=VALUE;..." dotted paths into the FBcprAuxAgentConfig that build_fb_agent returns
                        (e.g. model.archi.f.hidden_dim=1024); VALUE is JSON (1024, false, 3e-4, "x").
   UFO_REF_RUNTIME_SET  "key=VALUE;..." into the FB preset's TRAIN_RUNTIME dict (e.g. log_every_updates=10240).
3. Logging only (no change to training): after the agent is built it prints the trainable parameters of each
   network ("[ufo-ref] params ..."); each train_log.txt row gains, read from the simulator at the logging step
   (a snapshot of all envs, like the reference's own torso_* columns): ufo/root_height (mean root z, m) and
   ufo/dof_at_soft_limit_frac (fraction of env x joint outside the reference's soft limits, centre +- 0.95 of
   the half range). UFO_REF_MODULES_OUT=FILE writes the imported top-level modules and their files at exit.
4. UFO_REF_EAGER="name ..." leaves those agent methods uncompiled when compile is on (e.g. sample_mixed_z, whose
   fullgraph compile hits an inductor pattern-matcher error in torch 2.13 on the CPU); the others stay compiled.
"""

from __future__ import annotations

import atexit
import importlib.abc
import importlib.util
import json
import os
import sys
import types

_STUBBED = ("open3d", "stl", "wandb", "mediapy", "imageio_ffmpeg")
_NOOPS = {"mediapy": {"set_ffmpeg": lambda *a, **k: None}, "imageio_ffmpeg": {"get_ffmpeg_exe": lambda: "ffmpeg"}}


def _stub(name: str) -> types.ModuleType:
    mod = types.ModuleType(name)
    mod.__path__ = []  # a package, so that `from stl import mesh` finds the submodule stub

    def __getattr__(attr: str, _name: str = name):
        if attr.startswith("__"):
            raise AttributeError(attr)
        raise AttributeError(f"{_name} is a stub in this site (not installed; unused on the training path): "
                             f"{_name}.{attr} is not available")

    mod.__getattr__ = __getattr__
    mod.__ufo_stub__ = True
    for attr, fn in _NOOPS.get(name, {}).items():
        setattr(mod, attr, fn)
    sys.modules[name] = mod
    return mod


_FORCE = os.environ.get("UFO_REF_STUB_ALL") == "1"
for _name in _STUBBED:
    try:
        _found = not _FORCE and importlib.util.find_spec(_name) is not None
    except (ImportError, ValueError):
        _found = False
    if not _found:
        _stub(_name)
        if _name == "stl":
            sys.modules["stl"].mesh = _stub("stl.mesh")


def _parse(spec: str) -> list[tuple[str, object]]:
    out = []
    for item in filter(None, (s.strip() for s in spec.split(";"))):
        key, _, raw = item.partition("=")
        try:
            value = json.loads(raw)
        except json.JSONDecodeError:
            value = raw
        out.append((key.strip(), value))
    return out


def _set_path(cfg, path: list[str], value):
    """A copy of the (frozen pydantic) config with the field at `path` replaced."""
    head = path[0]
    if head not in type(cfg).model_fields:
        raise KeyError(f"UFO_REF_AGENT_SET: {type(cfg).__name__} has no field {head!r}")
    if len(path) == 1:
        return cfg.model_copy(update={head: value})
    return cfg.model_copy(update={head: _set_path(getattr(cfg, head), path[1:], value)})


def _patch_presets(module) -> None:
    for key, value in _parse(os.environ.get("UFO_REF_RUNTIME_SET", "")):
        if key not in module.FB_TRAIN_RUNTIME:
            raise KeyError(f"UFO_REF_RUNTIME_SET: TRAIN_RUNTIME has no key {key!r}")
        module.FB_TRAIN_RUNTIME[key] = value
        print(f"[ufo-ref] TRAIN_RUNTIME.{key} = {value!r}", flush=True)
    agent_sets = _parse(os.environ.get("UFO_REF_AGENT_SET", ""))
    if not agent_sets:
        return
    original = module.build_fb_agent

    def build_fb_agent(*args, **kwargs):
        cfg = original(*args, **kwargs)
        for key, value in agent_sets:
            cfg = _set_path(cfg, key.split("."), value)
            print(f"[ufo-ref] agent.{key} = {value!r}", flush=True)
        return type(cfg).model_validate(cfg.model_dump())  # model_copy does not validate: check the result once

    module.build_fb_agent = build_fb_agent


def _patch_workspace(module) -> None:
    import torch

    original_init = module.Workspace.__init__
    original_metrics = module.Workspace._get_torso_contact_force_metrics

    def __init__(self, *args, **kwargs):
        original_init(self, *args, **kwargs)
        counts = {name.lstrip("_"): sum(p.numel() for p in child.parameters() if p.requires_grad)
                  for name, child in self.agent._model.named_children() if not name.startswith("_target")}
        counts = {k: v for k, v in counts.items() if v}
        print(f"[ufo-ref] params trainable={sum(counts.values())} " + " ".join(f"{k}={v}" for k, v in counts.items()),
              flush=True)

    def _get_torso_contact_force_metrics(self, train_env):
        metrics = original_metrics(self, train_env)
        sim = getattr(getattr(train_env, "_env", train_env), "simulator", None)
        if sim is not None and hasattr(sim, "robot_root_states"):
            with torch.no_grad():
                lower, upper = sim.dof_pos_limits[:, 0], sim.dof_pos_limits[:, 1]
                out = (sim.dof_pos < lower) | (sim.dof_pos > upper)
                metrics["ufo/root_height"] = round(sim.robot_root_states[:, 2].float().mean().item(), 6)
                metrics["ufo/dof_at_soft_limit_frac"] = round(out.float().mean().item(), 6)
        return metrics

    module.Workspace.__init__ = __init__
    module.Workspace._get_torso_contact_force_metrics = _get_torso_contact_force_metrics


def _patch_fb_cpr_aux(module) -> None:
    eager = [n for n in os.environ.get("UFO_REF_EAGER", "").replace(",", " ").split() if n]
    if not eager:
        return
    cls = module.FBcprAuxAgent
    original = cls.setup_compile

    def setup_compile(self):
        original(self)
        for name in eager:  # back to the plain bound method: this one runs eagerly, the rest stays compiled
            setattr(self, name, getattr(cls, name).__get__(self, cls))
        print(f"[ufo-ref] eager (not compiled): {', '.join(eager)}", flush=True)

    cls.setup_compile = setup_compile


_HOOKS = {"humanoidverse.agents.presets": _patch_presets, "humanoidverse.training.workspace": _patch_workspace,
          "humanoidverse.agents.fb_cpr_aux.agent": _patch_fb_cpr_aux}


class _PostImport(importlib.abc.MetaPathFinder):
    """Runs a patch right after one of the modules in _HOOKS has executed."""

    def find_spec(self, name, path, target=None):
        if name not in _HOOKS:
            return None
        for finder in sys.meta_path:
            if finder is self or not hasattr(finder, "find_spec"):
                continue
            spec = finder.find_spec(name, path, target)
            if spec is not None:
                break
        else:
            return None
        exec_module, hook = spec.loader.exec_module, _HOOKS[name]

        def patched_exec(module):
            exec_module(module)
            hook(module)

        spec.loader.exec_module = patched_exec
        return spec


sys.meta_path.insert(0, _PostImport())


def _chain_next_sitecustomize() -> None:
    """This file shadows any sitecustomize later on sys.path (e.g. the image's): run that one too."""
    here = os.path.realpath(__file__)
    for entry in sys.path:
        candidate = os.path.join(entry or ".", "sitecustomize.py")
        if os.path.isfile(candidate) and os.path.realpath(candidate) != here:
            with open(candidate) as f:
                exec(compile(f.read(), candidate, "exec"), {"__name__": "sitecustomize_next", "__file__": candidate})
            return


_chain_next_sitecustomize()

if os.environ.get("UFO_REF_MODULES_OUT"):
    @atexit.register
    def _dump_modules(path=os.environ["UFO_REF_MODULES_OUT"]):
        tops = {}
        for name, mod in list(sys.modules.items()):
            top = name.split(".")[0]
            if top not in tops:
                tops[top] = "stub" if getattr(sys.modules.get(top), "__ufo_stub__", False) else \
                    str(getattr(sys.modules.get(top), "__file__", None) or "builtin")
        with open(path, "w") as f:
            for top in sorted(tops):
                f.write(f"{top}\t{tops[top]}\n")
SITE
}

if [ -n "${CPU_SITE:-}" ]; then
  mkdir -p "$work/w"
  for p in $WARP $MJLAB $PINNED $CPU_EXTRA; do dlhost "$work/w" "$p"; done
  antlr_wheel "$work/w"
  rm -rf "$CPU_SITE" && mkdir -p "$CPU_SITE"
  "$PY" -m pip install -q --no-index --no-deps --no-compile --target "$CPU_SITE" "$work"/w/*.whl
  write_sitecustomize "$CPU_SITE/sitecustomize.py"
  echo "installed into $CPU_SITE: $(ls "$work/w" | wc -l) wheels"
  exit 0
fi

grep -qx '/.gpu-ref/' .git/info/exclude 2>/dev/null || echo '/.gpu-ref/' >> .git/info/exclude
mkdir -p "$work/files" "$work/warp" "$work/mjlab"
for p in $PINNED; do dl312 "$work/files" "$p"; done
antlr_wheel "$work/files"
n_wheels=$(ls "$work"/files/*.whl | wc -l)
[ "$n_wheels" -eq $(( $(echo $PINNED | wc -w) + 1 )) ] || { echo "expected $(( $(echo $PINNED | wc -w) + 1 )) wheels, got $n_wheels" >&2; exit 1; }
dl312 "$work/warp" "$WARP"
dl312 "$work/mjlab" "$MJLAB"
# warp: the Python package as tar.xz, its CUDA library xz'd in two halves
mkdir -p "$work/slim" && (cd "$work/slim" && unzip -q "$work"/warp/warp_lang-*.whl)
# xz -9 of 291 MB takes minutes: kept in a cache keyed by the library's hash for the next build
cache=${XDG_CACHE_HOME:-$HOME/.cache}/ufo-gpu-ref
key=$(sha256sum "$work/slim/warp/bin/warp.so" | cut -c1-16)
if [ -f "$cache/warp-$key.so.xz" ]; then cp "$cache/warp-$key.so.xz" "$work/warp.so.xz"
else xz -T0 -9 -c "$work/slim/warp/bin/warp.so" > "$work/warp.so.xz" && mkdir -p "$cache" && cp "$work/warp.so.xz" "$cache/warp-$key.so.xz"
fi
rm -rf "$work/slim/warp/bin/warp.so" "$work/slim/warp/bin/warp-clang.so" "$work/slim/warp/examples" "$work/slim/warp/tests"
tar -cJf "$work/files/warp_slim.tar.xz" -C "$work/slim" .
half=$(( ($(stat -c %s "$work/warp.so.xz") + 1) / 2 ))
split -b "$half" -d -a 1 "$work/warp.so.xz" "$work/files/warp.so.xz.part"
# mjlab without asset_zoo's robot meshes (35 of its 37 MB)
mkdir -p "$work/mj" && (cd "$work/mj" && unzip -q "$work"/mjlab/mjlab-*.whl && rm -rf mjlab/asset_zoo/robots/*/xmls/assets)
tar -cJf "$work/files/mjlab_slim.tar.xz" -C "$work/mj" .
# the reference's source, and LAFAN1 G1 (its CSVs: the reference's manifest builder makes its ufo_pkl there)
tar -cJf "$work/files/ref_src.tar.xz" -C "$ref" --exclude=./cache --exclude=./assets --exclude=./runs --exclude=./.git .
tar -cJf "$work/files/lafan1_g1.tar.xz" -C "$(dirname "$lafan")" "$(basename "$lafan")"
write_sitecustomize "$work/files/sitecustomize.py"
if [ "${OURS_EXTRAS:-1}" = 1 ]; then
  # ours' two small needs that ../shared/tools/gpu-payload lacks, so that ours needs no .gpu-lite call: the
  # stripped G1 training model and POT without its 175 MB BSP-OT extension (as benchmarks/gpu_payload_lite.sh)
  mkdir -p "$work/model" "$work/pot"
  "$PY" -m ufo_core robot simplify g1 --out "$work/model" >/dev/null 2>&1
  cp "$work"/model/g1/*.xml "$work/files/g1_simplified.xml"
  dl312 "$work" pot==0.9.7.post1
  (cd "$work/pot" && unzip -q "$work"/pot-*.whl && rm ot/bsp/bsp_wrap.*.so \
    && printf '%s\n' '"""Stand-in for POT'"'"'s BSP-OT extension, left out of the GPU payload for its size."""' \
       'def bsp_solve_c(*args, **kwargs):' '    raise ImportError("BSP-OT is not in the GPU payload")' \
       'merge_bijections_c = bsp_solve_c' > ot/bsp/bsp_wrap.py && tar -cJf "$work/files/ours_pot_slim.tar.xz" .)
fi

rm -rf .gpu-ref && mkdir -p .gpu-ref
budget=$((BUDGET_MB * 1024 * 1024))
parts="a b c d e f"
# Largest files first, each into the first part with room (the two warp halves land in different parts).
for f in $(ls -S "$work/files"); do
  size=$(stat -c %s "$work/files/$f")
  placed=
  for d in $parts; do
    mkdir -p ".gpu-ref/$d"
    used=$(du -sb ".gpu-ref/$d" | cut -f1)
    if [ $((used + size + 65536)) -le "$budget" ]; then mv "$work/files/$f" ".gpu-ref/$d/"; placed=1; break; fi
  done
  [ -n "$placed" ] || { echo "cannot place $f within $BUDGET_MB MB parts" >&2; exit 1; }
done
for d in .gpu-ref/*/; do [ -n "$(ls -A "$d")" ] || rmdir "$d"; done
names=$(ls .gpu-ref | tr '\n' ' ')
last=$(ls .gpu-ref | tail -n 1)
(cd .gpu-ref && find . -type f | sort | xargs sha256sum) > "$work/SHA256SUMS"
mv "$work/SHA256SUMS" ".gpu-ref/$last/SHA256SUMS"
cat > ".gpu-ref/$last/setup.sh" <<SETUP
# Installs the reference payload on the GPU machine: packages into /tmp/refsite, the reference's source into
# /tmp/ufo-ref-gpu/src, LAFAN1 G1 into /tmp/ufo-ref-gpu/data, converted there by the reference's own manifest
# builder into its 10-s-clip ufo_pkl (/tmp/ufo-ref-gpu/src/cache/motion_data/lafan1_g1/). Each part ($names) must
# be in /tmp/ufo-ref-gpu (copied by its own call) or in .gpu-ref of this call's checkout.
# Roots (defaults as benchmarks/side_by_side.sh and gpu_env.sh expect): REF_ROOT, REF_SITE, OURS_GPU, OURS_SITE.
set -euo pipefail
R=\${REF_ROOT:-/tmp/ufo-ref-gpu}
S=\${REF_SITE:-/tmp/refsite}
OG=\${OURS_GPU:-/tmp/ufo-gpu}
OS=\${OURS_SITE:-/tmp/site}
mkdir -p \$R
for n in $names; do
  [ -d \$R/\$n ] || { [ -d .gpu-ref/\$n ] && cp -r .gpu-ref/\$n \$R/; } || { echo "missing part \$n: carry .gpu-ref/\$n and copy it to \$R first" >&2; exit 3; }
done
(cd \$R && sha256sum --quiet -c $last/SHA256SUMS) || { echo "a part is corrupt or incomplete" >&2; exit 3; }
rm -rf \$S && mkdir -p \$S
python3 -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --target \$S \$(ls \$R/*/*.whl)
tar -xJf \$(ls \$R/*/warp_slim.tar.xz) -C \$S
tar -xJf \$(ls \$R/*/mjlab_slim.tar.xz) -C \$S
cat \$(ls \$R/*/warp.so.xz.part0) \$(ls \$R/*/warp.so.xz.part1) | xz -d -T0 > \$S/warp/bin/warp.so
cp \$(ls \$R/*/sitecustomize.py) \$S/
rm -rf \$R/src \$R/data && mkdir -p \$R/src \$R/data
tar -xJf \$(ls \$R/*/ref_src.tar.xz) -C \$R/src
tar -xJf \$(ls \$R/*/lafan1_g1.tar.xz) -C \$R/data
cd \$R/src
export PYTHONPATH=\$S:\$R/src UFO_CACHE_DIR=\$R/cache PYTHONWARNINGS=ignore
python3 -m humanoidverse.tools.data_build --robot configs/robots/g1_29dof.yaml --source \$R/data/lafan1_g1 \\
  --format robot_state_csv --name lafan1_g1 --fps 30 --out \$R/data/lafan1_g1.yaml --force > \$R/data_build.log 2>&1 \
  || { tail -n 30 \$R/data_build.log; echo "the reference's data_build failed (log: \$R/data_build.log)" >&2; exit 4; }
grep -oE "full_motions=[0-9]+ train_clips=[0-9]+|train_data_paths: .*" \$R/data_build.log
if ls \$R/*/g1_simplified.xml >/dev/null 2>&1; then  # ours' model, POT and data where benchmarks/gpu_env.sh looks
  mkdir -p \$OG/model/g1 \$OS
  cp \$(ls \$R/*/g1_simplified.xml) \$OG/model/g1/g1_simplified.xml
  tar -xJf \$(ls \$R/*/ours_pot_slim.tar.xz) -C \$OS
  [ -e \$OG/lafan1_g1 ] || ln -s \$R/data/lafan1_g1 \$OG/lafan1_g1
fi
python3 -c "import warp, mujoco, mujoco_warp, mjlab, tensordict, torch, humanoidverse.train; warp.init(); print('ref site: warp', warp.__version__, 'mujoco', mujoco.__version__, 'mujoco_warp', mujoco_warp.__version__, 'tensordict', tensordict.__version__, 'torch', torch.__version__, torch.cuda.get_device_name() if torch.cuda.is_available() else 'no CUDA')"
SETUP
du -sb .gpu-ref/*/ | awk '{printf "%s %.1f MiB\n", $2, $1 / 1048576}'
for d in .gpu-ref/*/; do echo "$d: $(ls "$d" | tr '\n' ' ')"; done
echo "parts: $names(setup.sh is in .gpu-ref/$last: carry it last; copy each other part to /tmp/ufo-ref-gpu in its own call)"
