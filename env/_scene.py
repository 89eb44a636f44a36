"""The MuJoCo scene of a deployment, and line of sight by ray casting in it.

``scene_model(deployment)`` compiles the quadrotor scene with the deployment's flight volume, a marker per base
station and one static body per obstacle (geom group ``OBSTACLE_GROUP``; the vehicle collides with them in
dynamic flight, and they show in renders). ``SceneLineOfSight`` casts every UE → BS segment against those geoms
only (``mj_ray`` with a geom-group mask, so the vehicle's own geoms never block its links) and sums the
penetration loss of each obstacle it passes through: the MuJoCo answer to ``Deployment.loss_db``.
"""

from __future__ import annotations

import mujoco
import numpy as np

from toa5g.assets import QUADROTOR_XML, SCENE_XML
from toa5g.radio import Deployment

from . import _constants as names

OBSTACLE_GROUP = 3
_GROUP_MASK = np.array([int(g == OBSTACLE_GROUP) for g in range(6)], np.uint8)
BS_MARKER_PREFIX = "bs_"
OBSTACLE_PREFIX = "obstacle_"
_OBSTACLE_RGBA = (0.55, 0.5, 0.45, 0.85)
_OPAQUE_RGBA = (0.35, 0.3, 0.3, 1.0)


VEHICLE_PREFIX = "v{}_"
"""The name prefix of vehicle i ≥ 1 in a scene of several (``scene_model(..., vehicles=n)``); vehicle 0 has none."""


def scene_model(deployment: Deployment | None = None, vehicles: int = 1) -> mujoco.MjModel:
    """The compiled scene (``assets/quadrotor/scene.xml``) laid out for ``deployment`` (None: the file as it is),
    with ``vehicles`` quadrotors (the first as in the file, vehicle i ≥ 1 with its names prefixed ``v<i>_``)."""
    if deployment is None and vehicles == 1:
        return mujoco.MjModel.from_xml_path(str(SCENE_XML))
    spec = mujoco.MjSpec.from_file(str(SCENE_XML))
    for i in range(1, vehicles):
        vehicle = mujoco.MjSpec.from_file(str(QUADROTOR_XML))
        spec.worldbody.add_frame().attach_body(vehicle.body(names.BODY), VEHICLE_PREFIX.format(i), "")
    if deployment is None:
        return spec.compile()
    room = deployment.room
    geom = spec.geom("room")
    geom.pos, geom.size = room.center.tolist(), room.half_size.tolist()
    spec.stat.center = room.center.tolist()
    spec.stat.extent = float(np.linalg.norm(room.half_size) * 1.2)
    markers = sum(1 for s in spec.sites if s.name.startswith(BS_MARKER_PREFIX))
    for k in range(markers, len(deployment.bs)):
        spec.worldbody.add_site(name=f"{BS_MARKER_PREFIX}{k}", pos=[0, 0, 0], size=[0.25, 0, 0], rgba=[1, 0.2, 0.2, 0])
    for i, ob in enumerate(deployment.obstacles):
        body = spec.worldbody.add_body(name=f"{OBSTACLE_PREFIX}{i}", pos=list(ob.center))
        if ob.kind == "box":
            kind, size = mujoco.mjtGeom.mjGEOM_BOX, list(ob.half_size)
        else:
            kind, size = mujoco.mjtGeom.mjGEOM_CYLINDER, [ob.radius, ob.half_height, 0.0]
        rgba = _OPAQUE_RGBA if np.isinf(ob.penetration_loss_db) else _OBSTACLE_RGBA
        body.add_geom(name=f"{OBSTACLE_PREFIX}{i}", type=kind, size=size, group=OBSTACLE_GROUP, rgba=list(rgba),
                      contype=1, conaffinity=1)
    return spec.compile()


def visible_obstacles() -> mujoco.MjvOption:
    """Render options that show the obstacle geoms too (MuJoCo draws geom groups 0-2 by default)."""
    option = mujoco.MjvOption()
    option.geomgroup[OBSTACLE_GROUP] = 1
    return option


class SceneLineOfSight:
    """Penetration loss of every UE → BS link by ray casting in a scene built by ``scene_model``.

    ``loss_db(p_WU)`` takes (3,) or (N, 3) UE positions and returns (K,) or (N, K) losses [dB] (0: line of sight,
    inf: through an opaque obstacle). Each link is first cast once against the obstacle geoms of the scene
    (``mj_ray`` with a geom-group mask, so the vehicle's own geoms never block its links): no hit before the BS is a
    clear link. A blocked one is then cast against each obstacle geom on its own (``mju_rayGeom`` at the geom's
    pose), so a link through touching or overlapping obstacles pays each one's loss once. A ray that starts inside
    a geom meets its exit face, so a UE inside an obstacle counts it too: the answer of ``Deployment.loss_db``,
    which a test holds equal to this one.
    """

    def __init__(self, model: mujoco.MjModel, deployment: Deployment) -> None:
        self.model, self.deployment = model, deployment
        self.data = data = mujoco.MjData(model)
        mujoco.mj_kinematics(model, data)  # static bodies: their geom poses are all a ray needs
        self.p_WA = np.array(deployment.p_WA, float)
        self._geoms = []  # (pos, mat, size, type, loss) of each obstacle geom
        for i, ob in enumerate(deployment.obstacles):
            g = model.geom(f"{OBSTACLE_PREFIX}{i}").id
            self._geoms.append((data.geom_xpos[g].copy(), data.geom_xmat[g].copy(), model.geom_size[g].copy(),
                                int(model.geom_type[g]), ob.penetration_loss_db))
        self._hit = np.zeros(1, np.int32)

    def loss_db(self, p_WU: np.ndarray) -> np.ndarray:
        p = np.asarray(p_WU, float)
        if p.ndim == 1:
            return self._epoch(p)
        return np.array([self._epoch(row) for row in p]).reshape(len(p), len(self.p_WA))

    def _epoch(self, p_WU: np.ndarray) -> np.ndarray:
        out = np.zeros(len(self.p_WA))
        m, d, hit, first, each = self.model, self.data, self._hit, mujoco.mj_ray, mujoco.mju_rayGeom
        for k, p_WA in enumerate(self.p_WA):
            vec = p_WA - p_WU
            if vec @ vec < 1e-18 or not 0.0 <= first(m, d, p_WU, vec, _GROUP_MASK, 1, -1, hit) < 1.0 - 1e-9:
                continue  # the UE at the BS, or nothing between them
            out[k] = sum(loss for pos, mat, size, kind, loss in self._geoms
                         if 0.0 <= each(pos, mat, size, p_WU, vec, kind) < 1.0 - 1e-9)
        return out
