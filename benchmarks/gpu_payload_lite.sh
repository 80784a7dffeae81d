#!/usr/bin/env bash
# Build .gpu-lite/ (ignored by git): everything a GPU run needs whose worlds step on MuJoCo's CPU backend, in one
# folder that travels in one call (a call carries at most 64 MiB, the checkout included). It holds no warp:
# for MuJoCo-Warp runs use ../shared/tools/gpu-payload, whose warp-lang alone needs two calls.
#   contents: the Python wheels the GPU image lacks (mujoco, pluggy, pydantic, gymnasium, pyzmq, ...), POT
#   without its 175 MB BSP-OT extension (we only call ot.emd2), the stripped G1 training model, LAFAN1 G1
#   and g1_moves as tar.xz, and the GL loader packages (libEGL, libOpenGL, ...) for offscreen video with
#   MUJOCO_GL=egl on the NVIDIA driver (the image has the driver but not the loaders).
# Usage, from the project root (dev venv active):   bash benchmarks/gpu_payload_lite.sh
# On the GPU machine, in the command of the call that carries [".gpu-lite"]:   bash .gpu-lite/setup.sh
# then, in that call and every later one on the same warm machine:            . benchmarks/gpu_env.sh
set -euo pipefail
[ -d .git ] || { echo "run from the project root (a git checkout)" >&2; exit 2; }
shared=${UFO_SHARED:-../shared}
grep -qx '/.gpu-lite/' .git/info/exclude 2>/dev/null || echo '/.gpu-lite/' >> .git/info/exclude
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
dl() {
  python3 -m pip download -q --no-deps --only-binary=:all: --python-version 3.12 --implementation cp \
    --platform manylinux_2_28_x86_64 --platform manylinux_2_27_x86_64 --platform manylinux_2_17_x86_64 \
    --platform manylinux2014_x86_64 --platform manylinux1_x86_64 -d "$1" "$2" 2>&1 | grep -v '^WARNING' || true
}
rm -rf .gpu-lite && mkdir -p .gpu-lite/model "$work/pot"
for p in mujoco==4.0.1 mujoco-core==4.0.1 pluggy pydantic pydantic-core annotated-types typing-inspection \
         gymnasium farama-notifications pyzmq etils glfw pyopengl setuptools==80.9.0; do dl .gpu-lite "$p"; done
# setuptools: building this project's metadata there (benchmarks/gpu_env.sh) needs >= 77 (SPDX license strings),
# newer than the image may hold
dl "$work" pot==0.9.7.post1
(cd "$work/pot" && unzip -q "$work"/pot-*.whl && rm ot/bsp/bsp_wrap.*.so \
  && printf '%s\n' '"""Stand-in for POT'"'"'s BSP-OT extension, left out of the GPU payload for its size."""' \
     'def bsp_solve_c(*args, **kwargs):' '    raise ImportError("BSP-OT is not in the lite GPU payload")' \
     'merge_bijections_c = bsp_solve_c' > ot/bsp/bsp_wrap.py && tar -cJf "$OLDPWD/.gpu-lite/pot_slim.tar.xz" .)
python3 -m ufo_core robot simplify g1 --out "$work/model" >/dev/null
mkdir -p .gpu-lite/model/g1 && cp "$work"/model/g1/*.xml .gpu-lite/model/g1/g1_simplified.xml
tar -cJf .gpu-lite/lafan1_g1.tar.xz -C "$shared/data/motions" lafan1_g1
tar -cJf .gpu-lite/g1_moves.tar.xz -C "$shared/data/motions" g1_moves
mkdir -p .gpu-lite/gl /tmp/amd64/partial
apt_amd64='-oAPT::Architecture=amd64 -oAPT::Architectures=amd64 -oDir::State::Lists=/tmp/amd64'
apt-get $apt_amd64 update >/dev/null
(cd .gpu-lite/gl && apt-get $apt_amd64 download libvulkan1 libegl1 libglvnd0 libopengl0 libgl1 libglx0 libgles2 2>/dev/null)
cat > .gpu-lite/setup.sh <<'SETUP'
# Installs the lite payload on the GPU machine (run from the project root): wheels and POT into /tmp/site,
# the model and the motion sets into /tmp/ufo-gpu, where benchmarks/gpu_env.sh looks for them.
set -e
pip install -q --no-index --no-deps --no-compile --target /tmp/site .gpu-lite/*.whl
tar -xJf .gpu-lite/pot_slim.tar.xz -C /tmp/site
mkdir -p /tmp/ufo-gpu/model && cp -r .gpu-lite/model/* /tmp/ufo-gpu/model/
tar -xJf .gpu-lite/lafan1_g1.tar.xz -C /tmp/ufo-gpu
# g1_moves (evaluation runs only) may be left out to fit a call's 64 MiB beside a larger checkout
[ ! -f .gpu-lite/g1_moves.tar.xz ] || tar -xJf .gpu-lite/g1_moves.tar.xz -C /tmp/ufo-gpu
for f in .gpu-lite/gl/*.deb; do dpkg -x "$f" /; done
ldconfig
SETUP
du -sh .gpu-lite
