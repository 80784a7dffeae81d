"""Replace mesh colliders by fitted primitives, for fast MuJoCo-Warp training models.

MuJoCo-Warp handles mesh-mesh and mesh-primitive contacts far more slowly than primitive pairs, and a
humanoid MJCF typically collides through one mesh per link. `simplify_collisions` swaps every mesh
collision geom for a capsule or box fitted to the mesh's vertices, drops visual-only geoms (unless asked to
keep them) and the mesh assets nothing uses any more, and freezes every body's inertia to its compiled value
so that masses, inertias and kinematics are exactly those of the original model.

Fitting rule (in the mesh's compiled frame, where MuJoCo stores its vertices):

* Principal axes from PCA of the vertices; extents are the 1st–99th percentile ranges along each axis, so
  that thin tabs or a few stray vertices do not set the size.
* Capsule along the longest axis when the shape is rod-like: longest extent > 1.5 × the second *and* the
  second ≤ 2 × the third (a round-ish cross-section; a flat elongated plate is better served by a box).
  Radius = 95th percentile of the vertices' distance to the axis: a capsule has one radius along its whole
  length, so taking the maximum would let one flange or bolt head inflate the entire link and create
  spurious contacts with its neighbours. Half-length = the shortest that holds 98 % of the vertices within
  that radius (caps included), so the capsule ends where the link does instead of poking into the next one.
  A rod-like mesh whose capsule still holds fewer than 90 % of its vertices (an L-shaped bracket) gets a box.
* Otherwise an oriented box spanning the trimmed extents. PCA axes are ill-defined when the spread is
  nearly isotropic (a cube), so the mesh's own frame is tried too and the smaller box wins.

Collider styles (`shapes`). `"fitted"` (the default) stops there. `"capsules"` goes on to turn every box and
cylinder of a robot body (fitted or the MJCF's own) into capsules and spheres, because MuJoCo-Warp collides
box and cylinder pairs through its general convex (CCD) path while sphere and capsule pairs (with each other
and with the floor plane) have closed-form colliders (the reference's capsule-only G1 ran at 3.26 M physics
steps/s on an H100; on one H200 our G1 ran at 2.16 M fitted and 2.34 M with this style, docs/benchmarks.md). The
new shapes are derived from the box (a cylinder of radius R and half-height h counts as the box R, R, h of
its frame), not refitted to the mesh, so both styles share one frame and one set of extents. With the box's
half sizes sorted a ≥ b ≥ c:

* Feet (the bodies named in `feet`; `build_sim_model` passes the spec's foot key bodies) keep their support:
  a box on a foot becomes FOOT_ROWS thin capsules lying in its sole. The sole is the box face that looks
  down at qpos0; the capsules run along the sole's longer side with their segment ends on the sole's short
  edges, spaced evenly across its width from one long edge to the other, radius min(FOOT_CAPSULE_RADIUS,
  half-thickness), each resting on the sole plane. A capsule touches a plane at its segment ends, so on
  flat ground the outer rows touch exactly at the box's four sole corners and at the box's sole height (the
  support polygon of a box-plane contact); the middle row covers the sole's interior for contacts with
  other bodies. The price is that the geometry reaches one radius past the box's outline and that the
  upper part of the box no longer collides. Spheres and capsules on a foot are kept; a cylinder on a foot
  gets the rule of the next item.
* Other boxes: a sphere when near-isotropic (a ≤ SPHERE_MAX_SPREAD × c), radius ∛(abc), the volume of the
  ellipsoid inscribed in the box; else one capsule along the longest axis, radius √(bc), the area of the
  inscribed ellipse of the cross-section, and half-length a − radius, so that it ends where the box ends
  along its axis (a link keeps its reach, e.g. the lowest point of an ankle link).
* Geoms of the world body (floors, terrain) are left alone. Every new geom copies the contact parameters
  (contype, conaffinity, condim, priority, friction, solmix, solref, solimp, margin, gap; also group and
  rgba) of the geom it replaces.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal, get_args

import mujoco
import numpy as np

from ufo_core.errors import ConfigError

#: Rod-like test: longest extent over the second, and second over the third.
CAPSULE_ELONGATION = 1.5
CAPSULE_MAX_FLATNESS = 2.0
#: Percentiles that trim extents (both ends) and the capsule radius.
EXTENT_PERCENTILES = (1.0, 99.0)
RADIUS_PERCENTILE = 95.0
LENGTH_PERCENTILE = 98.0
#: A rod-like mesh whose capsule holds fewer of its vertices than this gets a box instead.
MIN_CAPSULE_COVERAGE = 0.9
#: Smallest half size of a fitted primitive (metres); keeps degenerate (flat) meshes compilable.
MIN_HALF_SIZE = 1e-3
#: "capsules" style: a box whose longest half size is at most this × its shortest becomes a sphere.
SPHERE_MAX_SPREAD = 1.25
#: "capsules" style, feet: capsules across the sole (≥ 2: both long edges, then evenly between) and their
#: radius (metres; at most the sole box's half-thickness).
FOOT_ROWS = 3
FOOT_CAPSULE_RADIUS = 0.005

ColliderStyle = Literal["fitted", "capsules"]
COLLIDER_STYLES: tuple[str, ...] = get_args(ColliderStyle)

_MESH = mujoco.mjtGeom.mjGEOM_MESH
_CAPSULE = mujoco.mjtGeom.mjGEOM_CAPSULE
_BOX = mujoco.mjtGeom.mjGEOM_BOX
_SPHERE = mujoco.mjtGeom.mjGEOM_SPHERE
_CYLINDER = mujoco.mjtGeom.mjGEOM_CYLINDER
#: Geom attributes the "capsules" style copies from a replaced geom onto the geoms that replace it.
_CONTACT_ATTRS = ("contype", "conaffinity", "condim", "priority", "friction", "solmix", "solref", "solimp",
                  "margin", "gap", "group", "rgba")


@dataclass(frozen=True)
class Primitive:
    """A fitted capsule or box: MuJoCo size and its pose (`pos`, rotation matrix `rot`) in the mesh frame."""

    type: mujoco.mjtGeom
    size: np.ndarray
    pos: np.ndarray
    rot: np.ndarray

    def contains(self, points: np.ndarray, tol: float = 1e-9) -> np.ndarray:
        """Boolean mask of `points` (same frame as `pos`) inside the primitive."""
        local = (points - self.pos) @ self.rot
        if self.type == _CAPSULE:
            radius, half = self.size[0], self.size[1]
            axis = np.clip(local[:, 2], -half, half)
            return np.linalg.norm(local - np.outer(axis, [0.0, 0.0, 1.0]), axis=1) <= radius + tol
        return np.all(np.abs(local) <= self.size + tol, axis=1)


@dataclass(frozen=True)
class FittedGeom:
    """One replaced mesh collider, for auditing the fit."""

    body: str
    geom: str
    mesh: str
    primitive: str
    size: tuple[float, ...]
    coverage: float  # fraction of the mesh's vertices inside the primitive


@dataclass(frozen=True)
class ConvertedGeom:
    """One box or cylinder that the "capsules" style replaced, and what replaced it."""

    body: str
    geom: str
    before: str  # box or cylinder
    after: tuple[str, ...]  # e.g. ("capsule",) or ("capsule", "capsule", "capsule") on a foot
    foot: bool


@dataclass(frozen=True)
class SimplifyReport:
    """Before/after numbers. Model sizes are `MjModel.nbuffer` (bytes of the compiled model's data buffer,
    dominated by mesh vertices, faces and convex hulls); XML sizes are UTF-8 bytes of `MjSpec.to_xml()`."""

    geom_types_before: dict[str, int]
    geom_types_after: dict[str, int]
    collision_geoms_before: int
    collision_geoms_after: int
    model_bytes_before: int
    model_bytes_after: int
    xml_bytes_before: int
    xml_bytes_after: int
    fits: list[FittedGeom] = field(default_factory=list)
    shapes: str = "fitted"
    converted: list[ConvertedGeom] = field(default_factory=list)

    def format(self) -> str:
        """Plain-text summary for the CLI."""
        types = sorted(set(self.geom_types_before) | set(self.geom_types_after))
        rows = [f"  {t:<10} {self.geom_types_before.get(t, 0):>5} -> {self.geom_types_after.get(t, 0)}"
                for t in types]
        worst = min(self.fits, key=lambda f: f.coverage, default=None)
        lines = ["geoms by type (before -> after):", *rows,
                 f"collision geoms: {self.collision_geoms_before} -> {self.collision_geoms_after}",
                 f"compiled model (nbuffer): {self.model_bytes_before:,} -> {self.model_bytes_after:,} bytes",
                 f"XML: {self.xml_bytes_before:,} -> {self.xml_bytes_after:,} bytes",
                 f"mesh colliders replaced: {len(self.fits)}"]
        if worst is not None:
            lines.append(f"lowest vertex coverage: {worst.coverage:.1%} ({worst.body}, {worst.primitive})")
        if self.shapes != "fitted":
            feet = sum(c.foot for c in self.converted)
            lines.append(f"collider style '{self.shapes}': {len(self.converted)} boxes/cylinders replaced "
                         f"({feet} foot soles)")
        return "\n".join(lines)


@dataclass(frozen=True)
class SimplifiedModel:
    """The simplified model: compiled, as MJCF text, and what changed."""

    model: mujoco.MjModel
    xml: str
    report: SimplifyReport
    source: Path

    def write(self, directory: Path, filename: str | None = None) -> Path:
        """Save the MJCF into `directory` (default name `<source stem>_simplified.xml`) and return its path.
        Without kept visuals it references no mesh file; kept visual meshes are found through an absolute
        meshdir pointing at the original model's folder. Either way it loads from any folder."""
        directory.mkdir(parents=True, exist_ok=True)
        path = directory / (filename or f"{self.source.stem}_simplified.xml")
        path.write_text(self.xml)
        return path


def collision_geoms(model: mujoco.MjModel) -> set[int]:
    """Geoms that can touch something: nonzero contype or conaffinity, or part of an explicit contact pair."""
    paired = {int(g) for g in (*model.pair_geom1, *model.pair_geom2)}
    return {g for g in range(model.ngeom) if model.geom_contype[g] or model.geom_conaffinity[g]} | paired


def fit_primitive(vertices: np.ndarray) -> Primitive:
    """Fit a capsule or an oriented box to an (n, 3) vertex cloud (rules in the module docstring)."""
    centroid = vertices.mean(axis=0)
    _, eigvecs = np.linalg.eigh(np.cov((vertices - centroid).T))
    lo, hi = _trimmed_range((vertices - centroid) @ eigvecs)
    order = np.argsort(lo - hi)  # longest extent first
    axes, lo, hi = eigvecs[:, order], lo[order], hi[order]
    if np.linalg.det(axes) < 0:  # keep a right-handed frame
        axes[:, 2] *= -1.0
        lo[2], hi[2] = -hi[2], -lo[2]
    extent = hi - lo
    mid = (lo + hi) / 2.0
    rod_like = (extent[0] > CAPSULE_ELONGATION * extent[1]
                and extent[1] <= CAPSULE_MAX_FLATNESS * max(extent[2], MIN_HALF_SIZE))
    pca_box = _box(centroid, axes, lo, hi)
    own_box = _box(np.zeros(3), np.eye(3), *_trimmed_range(vertices))
    box = min(pca_box, own_box, key=lambda b: float(np.prod(b.size)))
    if rod_like:
        capsule = _capsule(vertices - centroid, centroid, axes, mid)
        if capsule.contains(vertices).mean() >= MIN_CAPSULE_COVERAGE:
            return capsule
    return box


def _capsule(centred: np.ndarray, centroid: np.ndarray, axes: np.ndarray, mid: np.ndarray) -> Primitive:
    """Capsule along axes[:, 0] through `mid` (PCA coordinates): radius from the radial percentile, then the
    shortest half-length that holds LENGTH_PERCENTILE % of the vertices within that radius."""
    local = centred @ axes - mid
    radial = np.linalg.norm(local[:, 1:], axis=1)
    radius = max(float(np.percentile(radial, RADIUS_PERCENTILE)), MIN_HALF_SIZE)
    within = radial <= radius
    # a vertex at axial offset a and radial distance d is inside once half >= |a| - sqrt(r² - d²)
    needed = np.abs(local[within, 0]) - np.sqrt(radius**2 - radial[within] ** 2)
    half_length = max(float(np.percentile(needed, LENGTH_PERCENTILE)), MIN_HALF_SIZE)
    rot = axes[:, [1, 2, 0]]  # MuJoCo capsules lie along their local z; a cyclic permutation keeps det +1
    return Primitive(_CAPSULE, np.array([radius, half_length, 0.0]), centroid + axes @ mid, rot)


def _trimmed_range(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    lo, hi = np.percentile(points, EXTENT_PERCENTILES, axis=0)
    return lo, hi


def _box(origin: np.ndarray, axes: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> Primitive:
    """Box spanning [lo, hi] along the columns of `axes`, measured from `origin`."""
    half = np.maximum((hi - lo) / 2.0, MIN_HALF_SIZE)
    return Primitive(_BOX, half, origin + axes @ ((lo + hi) / 2.0), axes)


def simplify_collisions(mjcf_path: Path, *, keep_visuals: bool = False, shapes: ColliderStyle = "fitted",
                        feet: tuple[str, ...] = ()) -> SimplifiedModel:
    """Replace mesh collision geoms of the MJCF at `mjcf_path` by fitted primitives (see module docstring);
    with `shapes="capsules"`, then replace every box and cylinder of a robot body by capsules and spheres,
    with sole rows on the bodies named in `feet`.

    Collision geoms are those with a nonzero contype or conaffinity, or named in an explicit contact pair.
    Everything else (joints, inertias, actuators, keyframes, excludes) is kept; body inertias are frozen to
    their compiled values so that removing geoms cannot change a mass.
    """
    if shapes not in COLLIDER_STYLES:
        raise ConfigError(f"unknown collider style {shapes!r}; choose one of {', '.join(COLLIDER_STYLES)}",
                          field="colliders")
    path = Path(mjcf_path).expanduser().resolve()
    try:
        spec = mujoco.MjSpec.from_file(str(path))
        original = spec.compile()
    except ValueError as exc:
        raise ConfigError(f"MuJoCo could not compile the MJCF: {exc}", field="mjcf", source=path) from None
    xml_before = spec.to_xml()
    _make_asset_dirs_absolute(spec)
    geoms = _spec_geoms_by_id(spec, original, path)
    colliders = collision_geoms(original)

    missing = [f for f in feet if mujoco.mj_name2id(original, mujoco.mjtObj.mjOBJ_BODY, f) < 0]
    if missing:
        raise ConfigError(f"feet {missing} are not bodies of the MJCF", field="colliders", source=path)
    foot_ids = {mujoco.mj_name2id(original, mujoco.mjtObj.mjOBJ_BODY, f) for f in feet}
    down = _body_down_at_qpos0(original)

    _freeze_inertias(spec, original)
    fits: list[FittedGeom] = []
    converted: list[ConvertedGeom] = []
    for gid, geom in enumerate(geoms):
        if gid not in colliders:
            if not keep_visuals:
                spec.delete(geom)
            continue
        if original.geom_type[gid] == _MESH:
            fit, prim = _replace_mesh(spec, geom, original, gid)
            fits.append(fit)
            shape = (prim.type, prim.size, *_body_pose(original, gid, prim))
        else:
            shape = (original.geom_type[gid], original.geom_size[gid], original.geom_pos[gid],
                     _quat_to_mat(original.geom_quat[gid]))
            if geom.meshname:  # a primitive MuJoCo fitted to a mesh: keep its compiled shape, drop the mesh
                _set_pose(spec, geom, shape[2], shape[3])
                geom.size = shape[1]
                geom.meshname = ""
        body = int(original.geom_bodyid[gid])
        if shapes == "capsules" and body > 0 and int(shape[0]) in (_BOX, _CYLINDER):
            converted.append(_replace_with_capsules(spec, geom, original, gid, shape,
                                                    down[body] if body in foot_ids else None))
    used = {g.meshname for g in spec.geoms if g.meshname}
    for mesh in [m for m in spec.meshes if m.name not in used]:
        spec.delete(mesh)

    try:
        model = spec.compile()
    except ValueError as exc:
        raise ConfigError(f"the simplified model does not compile: {exc}", source=path) from None
    xml = spec.to_xml()
    report = SimplifyReport(
        geom_types_before=geom_type_counts(original), geom_types_after=geom_type_counts(model),
        collision_geoms_before=len(colliders), collision_geoms_after=len(collision_geoms(model)),
        model_bytes_before=int(original.nbuffer), model_bytes_after=int(model.nbuffer),
        xml_bytes_before=len(xml_before.encode()), xml_bytes_after=len(xml.encode()), fits=fits, shapes=shapes,
        converted=converted)
    return SimplifiedModel(model=model, xml=xml, report=report, source=path)


def _make_asset_dirs_absolute(spec: mujoco.MjSpec) -> None:
    """Point meshdir/texturedir at the original folder, so the output compiles from any cwd or folder."""
    root = Path(spec.modelfiledir)
    spec.meshdir = str((root / spec.meshdir).resolve())
    spec.texturedir = str((root / spec.texturedir).resolve())


def _spec_geoms_by_id(spec: mujoco.MjSpec, model: mujoco.MjModel, path: Path) -> list[mujoco.MjsGeom]:
    """Spec geoms in compiled order, checked to sit on the same body with the same type as compiled."""
    by_id = {g.id: g for g in spec.geoms}
    out = []
    for gid in range(model.ngeom):
        geom = by_id.get(gid)
        if (geom is None or geom.parent.id != model.geom_bodyid[gid]
                or int(geom.type) != int(model.geom_type[gid])):
            body = model.body(model.geom_bodyid[gid]).name
            raise ConfigError(f"compiled geom {gid} (body '{body}') has no matching MjSpec geom on the same "
                              "body with the same type; models compiled with fusestatic or with generated "
                              "geoms are not supported", source=path)
        out.append(geom)
    return out


def _freeze_inertias(spec: mujoco.MjSpec, model: mujoco.MjModel) -> None:
    """Write each body's compiled inertia as an explicit inertial, so geoms no longer affect it."""
    for body in spec.bodies:
        bid = body.id
        if bid <= 0:
            continue
        body.explicitinertial = True
        body.mass = float(model.body_mass[bid])
        body.ipos = model.body_ipos[bid]
        body.iquat = model.body_iquat[bid]
        body.ialt.type = mujoco.mjtOrientation.mjORIENTATION_QUAT
        body.inertia = model.body_inertia[bid]
        body.fullinertia = [np.nan, 0.0, 0.0, 0.0, 0.0, 0.0]
    spec.compiler.inertiafromgeom = mujoco.mjtInertiaFromGeom.mjINERTIAFROMGEOM_FALSE


def _replace_mesh(spec: mujoco.MjSpec, geom: mujoco.MjsGeom, model: mujoco.MjModel,
                  gid: int) -> tuple[FittedGeom, Primitive]:
    mesh_id = int(model.geom_dataid[gid])
    start, count = model.mesh_vertadr[mesh_id], model.mesh_vertnum[mesh_id]
    vertices = np.asarray(model.mesh_vert[start:start + count], dtype=float)
    prim = fit_primitive(vertices)
    geom_rot = _quat_to_mat(model.geom_quat[gid])
    _set_pose(spec, geom, model.geom_pos[gid] + geom_rot @ prim.pos, geom_rot @ prim.rot)
    mesh_name = geom.meshname
    geom.type = prim.type
    geom.size = prim.size
    geom.fromto = [np.nan] * 6
    geom.meshname = ""
    fit = FittedGeom(body=model.body(model.geom_bodyid[gid]).name, geom=geom.name, mesh=mesh_name,
                     primitive=_type_name(prim.type), size=tuple(float(s) for s in prim.size),
                     coverage=float(prim.contains(vertices).mean()))
    return fit, prim


def _body_pose(model: mujoco.MjModel, gid: int, prim: Primitive) -> tuple[np.ndarray, np.ndarray]:
    """Pose (pos, rotation matrix) in the body frame of primitive `prim`, fitted in geom `gid`'s mesh frame."""
    geom_rot = _quat_to_mat(model.geom_quat[gid])
    return model.geom_pos[gid] + geom_rot @ prim.pos, geom_rot @ prim.rot


# ---------------------------------------------------------------------- "capsules" style
def _body_down_at_qpos0(model: mujoco.MjModel) -> np.ndarray:
    """World −z in each body's frame at qpos0, (nbody, 3): which way a foot's sole faces."""
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    return np.einsum("bji,j->bi", data.xmat.reshape(-1, 3, 3), [0.0, 0.0, -1.0])


def box_half_sizes(geom_type: int, size: np.ndarray) -> np.ndarray:
    """Half sizes of a box, or of a cylinder's box (radius, radius, half-height), in the geom's frame."""
    if int(geom_type) == _CYLINDER:
        return np.array([size[0], size[0], size[1]], dtype=float)
    return np.asarray(size[:3], dtype=float)


def capsules_for_box(half: np.ndarray, pos: np.ndarray, rot: np.ndarray,
                     sole_down: np.ndarray | None = None) -> list[Primitive]:
    """Capsules or a sphere replacing the box of half sizes `half` at (`pos`, `rot`), all in one frame (the
    body's). `sole_down`: for a foot, the downward direction in that frame; the box becomes sole rows. Rules
    in the module docstring."""
    if sole_down is not None:
        return _sole_capsules(half, pos, rot, np.asarray(sole_down, dtype=float))
    order = np.argsort(-half, kind="stable")  # longest first; ties keep the frame's order
    a, b, c = half[order]
    if a <= SPHERE_MAX_SPREAD * c:
        radius = float(np.cbrt(a * b * c))
        return [Primitive(_SPHERE, np.array([radius, 0.0, 0.0]), np.asarray(pos, dtype=float), np.eye(3))]
    radius = float(np.sqrt(b * c))
    axes = rot[:, order[[1, 2, 0]]]  # capsules lie along their local z
    if np.linalg.det(axes) < 0:
        axes[:, 0] *= -1.0
    return [Primitive(_CAPSULE, np.array([radius, max(a - radius, MIN_HALF_SIZE), 0.0]),
                      np.asarray(pos, dtype=float), axes)]


def _sole_capsules(half: np.ndarray, pos: np.ndarray, rot: np.ndarray, down: np.ndarray) -> list[Primitive]:
    normal_axis = int(np.argmax(np.abs(rot.T @ down)))
    normal = rot[:, normal_axis] * np.sign(rot[:, normal_axis] @ down)  # points out of the sole
    length_axis, width_axis = sorted((i for i in range(3) if i != normal_axis), key=lambda i: -half[i])
    along, across = rot[:, length_axis], rot[:, width_axis]
    thick, length, width = half[normal_axis], half[length_axis], half[width_axis]
    radius = min(FOOT_CAPSULE_RADIUS, thick)
    side = np.cross(along, normal)  # capsule frame: x, y across the capsule, z along it, right-handed
    frame = np.column_stack([normal, side, along])
    out = []
    for offset in np.linspace(-width, width, FOOT_ROWS):
        centre = pos + normal * (thick - radius) + across * offset
        out.append(Primitive(_CAPSULE, np.array([radius, length, 0.0]), centre, frame))
    return out


def _replace_with_capsules(spec: mujoco.MjSpec, geom: mujoco.MjsGeom, model: mujoco.MjModel, gid: int,
                           shape: tuple, sole_down: np.ndarray | None) -> ConvertedGeom:
    """Turn `geom` (a box or cylinder with body-frame `shape` = (type, size, pos, rot)) into the first of its
    replacements and add the others to its body, with the same contact parameters."""
    geom_type, size, pos, rot = shape
    before = _type_name(geom_type)
    prims = capsules_for_box(box_half_sizes(geom_type, size), pos, rot, sole_down)
    for i, prim in enumerate(prims):
        if i == 0:
            target = geom
        else:
            target = geom.parent.add_geom()
            if geom.name:
                target.name = f"{geom.name}_sole{i}"
            for attr in _CONTACT_ATTRS:
                setattr(target, attr, getattr(geom, attr))
        _set_pose(spec, target, prim.pos, prim.rot)
        target.type = prim.type
        target.size = prim.size
        target.fromto = [np.nan] * 6
        target.meshname = ""
    return ConvertedGeom(body=model.body(model.geom_bodyid[gid]).name, geom=geom.name, before=before,
                         after=tuple(_type_name(p.type) for p in prims), foot=sole_down is not None)


def _set_pose(spec: mujoco.MjSpec, geom: mujoco.MjsGeom, body_pos: np.ndarray, body_rot: np.ndarray) -> None:
    """Set a geom's pose given in its body's frame, undoing any <frame> elements it sits in."""
    frame_pos, frame_rot = np.zeros(3), np.eye(3)
    frame = geom.frame
    while frame is not None:  # innermost first: F = outer ∘ ... ∘ inner
        rot = _quat_to_mat(_spec_quat(spec, frame))
        frame_pos, frame_rot = np.asarray(frame.pos) + rot @ frame_pos, rot @ frame_rot
        frame = frame.frame
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, (frame_rot.T @ body_rot).flatten())
    geom.pos = frame_rot.T @ (body_pos - frame_pos)
    geom.quat = quat
    geom.alt.type = mujoco.mjtOrientation.mjORIENTATION_QUAT


def _spec_quat(spec: mujoco.MjSpec, element: mujoco.MjsFrame) -> np.ndarray:
    if element.alt.type == mujoco.mjtOrientation.mjORIENTATION_QUAT:
        quat = np.asarray(element.quat, dtype=float)
        return quat / np.linalg.norm(quat)
    return np.asarray(spec.resolve_orientation(spec.compiler.degree, spec.compiler.eulerseq, element.alt))


def _quat_to_mat(quat: np.ndarray) -> np.ndarray:
    mat = np.zeros(9)
    mujoco.mju_quat2Mat(mat, np.asarray(quat, dtype=float))
    return mat.reshape(3, 3)


def _type_name(geom_type: int) -> str:
    return mujoco.mjtGeom(int(geom_type)).name.removeprefix("mjGEOM_").lower()


def geom_type_counts(model: mujoco.MjModel) -> dict[str, int]:
    """Geoms of `model` by type, sorted by name, e.g. {"capsule": 21, "plane": 1, "sphere": 15}."""
    return dict(sorted(Counter(_type_name(t) for t in model.geom_type).items()))
