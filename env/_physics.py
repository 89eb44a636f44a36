"""The MuJoCo quadrotor: loading, named read-outs, and kinematic replay for the ideal IMU.

Conventions pinned in tests: free-joint qpos[3:7] is q_WB (wxyz), qvel[0:3] is v_WB in W,
qvel[3:6] is w_WB_B in B, qacc[0:3] is a_WB in W and qacc[3:6] the angular acceleration in B.
With qpos/qvel/qacc set, ``mj_inverse`` evaluates the sensors, so the gyro and accelerometer at
the ``imu`` site read w_WB_B and R_BW(a_WB − g_W) exactly.
"""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np

from toa5g.assets import SCENE_XML
from toa5g.radio import Deployment

from . import _constants as names
from ._imu import ImuData
from ._scene import BS_MARKER_PREFIX, scene_model
from ._trajectory import Kinematics


class QuadrotorPhysics:
    """One compiled MuJoCo model and its data; never recompiled on reset."""

    def __init__(self, xml_path: str | Path = SCENE_XML, deployment: Deployment | None = None) -> None:
        """``deployment``: lay the scene out for it (room, BS markers, obstacles; see ``scene_model``)."""
        if deployment is not None and Path(xml_path) != Path(SCENE_XML):
            raise ValueError("a deployment lays out the packaged scene; pass xml_path or deployment, not both")
        self.model = scene_model(deployment) if deployment is not None else mujoco.MjModel.from_xml_path(str(xml_path))
        self.data = mujoco.MjData(self.model)
        m = self.model
        joint = m.joint(names.ROOT_JOINT)
        self._qpos = slice(joint.qposadr[0], joint.qposadr[0] + 7)
        self._qvel = slice(joint.dofadr[0], joint.dofadr[0] + 6)
        gyro, acc = m.sensor(names.GYRO), m.sensor(names.ACCELEROMETER)
        self._gyro = slice(gyro.adr[0], gyro.adr[0] + 3)
        self._acc = slice(acc.adr[0], acc.adr[0] + 3)
        self._bs_sites = [i for i in range(m.nsite) if m.site(i).name.startswith(BS_MARKER_PREFIX)]
        self.body_id = m.body(names.BODY).id

    @property
    def mass(self) -> float:
        """Total mass of the quadrotor [kg]."""
        return float(self.model.body_subtreemass[self.body_id])

    def reset(self, keyframe: str = names.HOVER_KEY) -> None:
        mujoco.mj_resetDataKeyframe(self.model, self.data, self.model.key(keyframe).id)
        mujoco.mj_forward(self.model, self.data)

    def show_base_stations(self, p_WA: np.ndarray) -> None:
        """Show markers at the BS positions (W) [m]; unused markers are hidden."""
        p_WA = np.asarray(p_WA, float).reshape(-1, 3)
        if len(p_WA) > len(self._bs_sites):
            raise ValueError(f"the scene has {len(self._bs_sites)} BS markers, got {len(p_WA)} positions")
        for k, site in enumerate(self._bs_sites):
            shown = k < len(p_WA)
            self.model.site_pos[site] = p_WA[k] if shown else 0.0
            self.model.site_rgba[site, 3] = 1.0 if shown else 0.0

    def ideal_imu(self, kin: Kinematics) -> ImuData:
        """Gyro and accelerometer of MuJoCo's own sensors with the body put in each state of ``kin``."""
        m, d = self.model, self.data
        n = len(kin.t)
        w = np.empty((n, 3))
        a = np.empty((n, 3))
        qpos, qvel = d.qpos, d.qvel
        qacc = d.qacc
        for i in range(n):
            qpos[self._qpos] = np.concatenate([kin.p_WB[i], kin.q_WB[i]])
            qvel[self._qvel] = np.concatenate([kin.v_WB[i], kin.w_WB_B[i]])
            qacc[self._qvel] = np.concatenate([kin.a_WB[i], kin.alpha_WB_B[i]])
            mujoco.mj_inverse(m, d)
            w[i] = d.sensordata[self._gyro]
            a[i] = d.sensordata[self._acc]
        return ImuData(kin.t.copy(), w, a)
