# Source on the offline GPU machine after the payload's setup.sh (see ../shared/tools/gpu-payload): puts the
# simulator stack and this checkout on the path. The checkout's sources come first on the path, so code
# changed since the last call on a warm machine is what runs; /tmp/site2 holds the installed distributions'
# metadata (entry points: robots, agents). Usage: . benchmarks/gpu_env.sh
if [ ! -d /tmp/site2/ufo_core ]; then
  # the payload's setuptools (/tmp/site) builds the metadata: the project needs >= 77, the image's may be older
  PYTHONPATH=/tmp/site pip install -q --no-deps --no-build-isolation --target /tmp/site2 . plugins/ufo_robots \
    plugins/ufo_fb plugins/ufo_tech >/dev/null
fi
export PYTHONPATH=$PWD/src:$PWD/plugins/ufo_robots/src:$PWD/plugins/ufo_fb/src:$PWD/plugins/ufo_tech/src:/tmp/site:/tmp/site2
export UFO_G1_MJCF=$PWD/.gpu-model/g1/g1_simplified.xml
[ -f "$UFO_G1_MJCF" ] || export UFO_G1_MJCF=/tmp/ufo-gpu/model/g1/g1_simplified.xml
export WARP_CACHE_PATH=/tmp/warpcache
# EGL only once the lite payload's GL loader is installed: with MUJOCO_GL=egl and no libEGL, `import mujoco`
# itself fails (PyOpenGL finds no platform), which stops a warp-only run that never renders.
if ldconfig -p 2>/dev/null | grep -q 'libEGL\.so\.1'; then
  export MUJOCO_GL=egl PYOPENGL_PLATFORM=egl
else
  unset MUJOCO_GL PYOPENGL_PLATFORM
fi
vendor=/usr/local/nvidia/share/glvnd/egl_vendor.d/10_nvidia.json  # the driver's EGL, for the carried loader
[ -f "$vendor" ] && export __EGL_VENDOR_LIBRARY_FILENAMES=$vendor
export LAFAN=/tmp/ufo-gpu/lafan1_g1
export G1_MOVES=/tmp/ufo-gpu/g1_moves
export PYTHONWARNINGS="ignore::SyntaxWarning"  # POT, installed without compiled bytecode, warns on every import
