"""Collision simplification: on the real G1 model and on inline meshes with known answers."""

from __future__ import annotations

import os
from pathlib import Path

import mujoco
import numpy as np
import pytest

from ufo_core.robot.simplify import SimplifiedModel, simplify_collisions

MESH = mujoco.mjtGeom.mjGEOM_MESH
CAPSULE = mujoco.mjtGeom.mjGEOM_CAPSULE
BOX = mujoco.mjtGeom.mjGEOM_BOX


def _g1_path() -> Path:
    from ufo_robots.g1 import g1_spec

    try:
        return g1_spec().mjcf.resolve()
    except Exception as exc:  # the asset wheel is optional in some environments
        pytest.skip(f"G1 MJCF not available: {exc}")


@pytest.fixture(scope="module")
def g1() -> tuple[mujoco.MjModel, SimplifiedModel]:
    """Original and simplified G1; simplified from another cwd through a relative path, so that the
    model's own meshdir must be honoured."""
    path = _g1_path()
    original = mujoco.MjModel.from_xml_path(str(path))
    cwd = os.getcwd()
    os.chdir(path.parent.parent)
    try:
        simplified = simplify_collisions(Path(path.parent.name) / path.name)
    finally:
        os.chdir(cwd)
    return original, simplified


def _collides(model: mujoco.MjModel, g: int) -> bool:
    return bool(model.geom_contype[g] or model.geom_conaffinity[g])


def _mat(quat: np.ndarray) -> np.ndarray:
    mat = np.zeros(9)
    mujoco.mju_quat2Mat(mat, quat)
    return mat.reshape(3, 3)


def _inside(model: mujoco.MjModel, g: int, body_points: np.ndarray, tol: float = 1e-6) -> np.ndarray:
    """Which body-frame points lie inside primitive geom g (capsule or box), computed from the model alone."""
    local = (body_points - model.geom_pos[g]) @ _mat(model.geom_quat[g])
    size = model.geom_size[g]
    if model.geom_type[g] == CAPSULE:
        z = np.clip(local[:, 2], -size[1], size[1])
        return np.hypot(np.hypot(local[:, 0], local[:, 1]), local[:, 2] - z) <= size[0] + tol
    assert model.geom_type[g] == BOX
    return np.all(np.abs(local) <= size + tol, axis=1)


def _mesh_vertices_in_body(model: mujoco.MjModel, g: int) -> np.ndarray:
    mesh = model.geom_dataid[g]
    start, count = model.mesh_vertadr[mesh], model.mesh_vertnum[mesh]
    return model.geom_pos[g] + model.mesh_vert[start:start + count].astype(float) @ _mat(model.geom_quat[g]).T


def _collision_geoms_by_body(model: mujoco.MjModel) -> dict[int, list[int]]:
    out: dict[int, list[int]] = {}
    for g in range(model.ngeom):
        if _collides(model, g):
            out.setdefault(int(model.geom_bodyid[g]), []).append(g)
    return out


def test_no_mesh_colliders_and_no_visuals(g1):
    original, simplified = g1
    m = simplified.model
    assert not any(m.geom_type[g] == MESH for g in range(m.ngeom))
    assert all(_collides(m, g) for g in range(m.ngeom)), "visual-only geoms should be gone"
    assert m.nmesh == 0
    n_collision = sum(_collides(original, g) for g in range(original.ngeom))
    assert m.ngeom == n_collision
    assert simplified.report.collision_geoms_before == simplified.report.collision_geoms_after == n_collision
    assert simplified.report.geom_types_after.get("mesh", 0) == 0
    assert sum(simplified.report.geom_types_before.values()) == original.ngeom


def test_inertia_and_kinematics_unchanged(g1):
    original, simplified = g1
    m = simplified.model
    assert (m.nq, m.nv, m.njnt, m.nbody, m.nu, m.nkey) == (original.nq, original.nv, original.njnt,
                                                           original.nbody, original.nu, original.nkey)
    for name in ("body_mass", "body_inertia", "body_ipos", "body_pos", "body_quat", "jnt_range",
                 "dof_armature", "key_qpos"):
        np.testing.assert_allclose(getattr(m, name), getattr(original, name), atol=1e-12, err_msg=name)
    np.testing.assert_allclose(np.abs(np.sum(m.body_iquat * original.body_iquat, axis=1)), 1.0, atol=1e-12)

    rng = np.random.default_rng(0)
    qpos = original.qpos0.copy()
    qpos[:3] = (0.1, -0.2, 0.8)
    qpos[3:7] = (0.9, 0.1, 0.2, 0.3) / np.linalg.norm((0.9, 0.1, 0.2, 0.3))
    lo, hi = original.jnt_range[1:].T
    qpos[7:] = rng.uniform(lo, hi)
    datas = []
    for model in (original, m):
        data = mujoco.MjData(model)
        data.qpos[:] = qpos
        mujoco.mj_kinematics(model, data)
        datas.append(data)
    np.testing.assert_allclose(datas[1].xpos, datas[0].xpos, atol=1e-12)
    np.testing.assert_allclose(datas[1].xquat, datas[0].xquat, atol=1e-12)


def test_primitives_cover_their_meshes(g1):
    original, simplified = g1
    before, after = _collision_geoms_by_body(original), _collision_geoms_by_body(simplified.model)
    assert before.keys() == after.keys()
    checked = 0
    for body, geoms in before.items():
        assert len(after[body]) == len(geoms)
        for g_old, g_new in zip(geoms, after[body], strict=True):
            if original.geom_type[g_old] != MESH:
                assert simplified.model.geom_type[g_new] == original.geom_type[g_old]
                continue
            inside = _inside(simplified.model, g_new, _mesh_vertices_in_body(original, g_old))
            assert inside.mean() >= 0.9, f"body {original.body(body).name}: {inside.mean():.1%} covered"
            checked += 1
    assert checked == len(simplified.report.fits) > 0


def test_written_xml_needs_no_meshes_and_is_small(g1, tmp_path):
    original, simplified = g1
    path = simplified.write(tmp_path)
    assert sorted(p.name for p in tmp_path.iterdir()) == [path.name]
    reloaded = mujoco.MjModel.from_xml_path(str(path))
    assert reloaded.ngeom == simplified.model.ngeom and reloaded.nmesh == 0
    np.testing.assert_allclose(reloaded.body_mass, original.body_mass, atol=1e-12)
    report = simplified.report
    assert report.model_bytes_before == original.nbuffer
    assert report.model_bytes_after == simplified.model.nbuffer < report.model_bytes_before / 100
    assert report.xml_bytes_after == len(path.read_bytes())
    assert "collision geoms: 36 -> 36" in report.format()


# ---------------------------------------------------------------------- synthetic meshes, known answers
ROD_HALF = (0.2, 0.02, 0.02)
ROD_CENTER = (0.1, 0.0, 0.05)  # vertex coordinates are offset: MuJoCo recentres them
CUBE_HALF = 0.05


Vec3 = tuple[float, float, float]


def _box_vertices(half: Vec3, center: Vec3 = (0.0, 0.0, 0.0)) -> np.ndarray:
    return np.array([[sx * half[0], sy * half[1], sz * half[2]]
                     for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) + np.asarray(center)


def _synthetic_xml() -> str:
    rod = " ".join(f"{c:.6f}" for c in _box_vertices(ROD_HALF, ROD_CENTER).ravel())
    cube = " ".join(f"{c:.6f}" for c in _box_vertices((CUBE_HALF,) * 3).ravel())
    return f"""
<mujoco model="synthetic">
  <compiler meshdir="assets"/>
  <asset>
    <mesh name="rod" vertex="{rod}"/>
    <mesh name="cube" vertex="{cube}"/>
    <mesh name="skin" file="skin.obj"/>
  </asset>
  <worldbody>
    <body name="b" pos="0 0 1">
      <freejoint/>
      <geom name="rod" type="mesh" mesh="rod" pos="0 0.1 0" euler="0 0 30"/>
      <frame pos="0.3 0 0" euler="0 0 45">
        <geom name="cube" type="mesh" mesh="cube" pos="0 0 0.1" euler="10 0 0"/>
      </frame>
      <geom name="skin" type="mesh" mesh="skin" contype="0" conaffinity="0"/>
    </body>
  </worldbody>
</mujoco>
"""


def _write_synthetic(folder: Path) -> Path:
    """The synthetic MJCF plus its one mesh file (a visual cube, as OBJ) under its meshdir."""
    (folder / "assets").mkdir(parents=True)
    corners = _box_vertices((0.06, 0.06, 0.06))
    faces = [(1, 3, 2), (2, 3, 4), (5, 6, 7), (6, 8, 7), (1, 2, 5), (2, 6, 5),
             (3, 7, 4), (4, 7, 8), (1, 5, 3), (3, 5, 7), (2, 4, 6), (4, 8, 6)]
    lines = [f"v {x} {y} {z}" for x, y, z in corners] + [f"f {a} {b} {c}" for a, b, c in faces]
    (folder / "assets" / "skin.obj").write_text("\n".join(lines) + "\n")
    path = folder / "synthetic.xml"
    path.write_text(_synthetic_xml())
    return path


def _rot(axis: str, degrees: float) -> np.ndarray:
    quat = np.zeros(4)
    mujoco.mju_axisAngle2Quat(quat, {"x": [1.0, 0, 0], "z": [0, 0, 1.0]}[axis], np.radians(degrees))
    return _mat(quat)


def test_synthetic_meshes_get_the_analytic_primitives(tmp_path):
    src = _write_synthetic(tmp_path / "src")
    original = mujoco.MjModel.from_xml_path(str(src))
    result = simplify_collisions(src)
    m = result.model
    assert m.ngeom == 2 and m.nmesh == 0
    np.testing.assert_allclose(m.body_mass, original.body_mass, rtol=1e-12)
    np.testing.assert_allclose(m.body_inertia, original.body_inertia, rtol=1e-12)

    rod = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "rod")
    assert m.geom_type[rod] == CAPSULE
    radius = np.hypot(ROD_HALF[1], ROD_HALF[2])
    # the shortest capsule of that radius holding the corners: its segment spans the full rod length
    np.testing.assert_allclose(m.geom_size[rod][:2], [radius, ROD_HALF[0]], atol=1e-6)
    rot30 = _rot("z", 30)
    np.testing.assert_allclose(m.geom_pos[rod], [0, 0.1, 0] + rot30 @ np.asarray(ROD_CENTER), atol=1e-6)
    assert abs(_mat(m.geom_quat[rod])[:, 2] @ (rot30 @ [1.0, 0, 0])) == pytest.approx(1.0, abs=1e-6)

    cube = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "cube")
    assert m.geom_type[cube] == BOX
    np.testing.assert_allclose(m.geom_size[cube], [CUBE_HALF] * 3, atol=1e-6)
    # the box's corners are the cube's corners in the body frame (frame ∘ geom pose)
    corners = _box_vertices((CUBE_HALF,) * 3)
    expected = np.array([0.3, 0, 0]) + (np.array([0, 0, 0.1]) + corners @ _rot("x", 10).T) @ _rot("z", 45).T
    got = m.geom_pos[cube] + _box_vertices(tuple(m.geom_size[cube])) @ _mat(m.geom_quat[cube]).T
    dist = np.linalg.norm(got[:, None, :] - expected[None, :, :], axis=2)
    assert np.all(dist.min(axis=1) < 1e-6)

    path = result.write(tmp_path / "out")
    assert mujoco.MjModel.from_xml_path(str(path)).ngeom == 2


def test_keep_visuals_keeps_meshes_loadable_elsewhere(tmp_path):
    src = _write_synthetic(tmp_path / "src")
    result = simplify_collisions(src, keep_visuals=True)
    assert result.report.geom_types_after == {"box": 1, "capsule": 1, "mesh": 1}
    assert result.model.nmesh == 1
    reloaded = mujoco.MjModel.from_xml_path(str(result.write(tmp_path / "elsewhere")))
    assert reloaded.ngeom == 3
