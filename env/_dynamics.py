"""Dynamic flight: MuJoCo integrates the quadrotor under rotor thrusts (the "follow / hover" mode).

Rotor thrust commands pass the actuator range and a first-order motor lag (time constant ``motor_tau_s``),
which MuJoCo integrates exactly at every physics step (the model's ``filterexact`` thrust actuators); a
linear drag −c·(v − wind) acts at the centre of mass. MuJoCo's own gyro/accelerometer read the
flight: after ``mj_step`` the sensors hold the values of the state the step started from, so each
IMU sample is stamped with that time. The frame collides with the floor (ground contact). The model is
compiled once; ``reset`` only rewrites the state.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

from toa5g.radio import Deployment

from . import _constants as names
from ._physics import QuadrotorPhysics

_NO_CONTACT = int(mujoco.mjtDisableBit.mjDSBL_CONTACT)
CLEARANCE_CALLS = 4
"""``QuadrotorFleet.advance`` tests its vehicles' clearance (``Clearance``) for this many calls ahead at once."""


@dataclass(frozen=True, kw_only=True)
class DynamicsConfig:
    """Actuation and disturbance settings.

    Args:
        motor_tau_s: first-order motor time constant [s] (0: thrust follows the command at once).
        drag_n_per_mps: linear drag coefficient [N/(m/s)] on the air-relative velocity.
        wind_mps: (3,) constant wind in W [m/s].
        gust_sigma_mps: std of a first-order Gauss–Markov gust added to the wind [m/s].
        gust_tau_s: its correlation time [s].
    """

    motor_tau_s: float = 0.02
    drag_n_per_mps: float = 0.1
    wind_mps: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gust_sigma_mps: float = 0.0
    gust_tau_s: float = 2.0

    def __post_init__(self) -> None:
        for name in ("motor_tau_s", "drag_n_per_mps", "gust_sigma_mps"):
            if not (np.isfinite(getattr(self, name)) and getattr(self, name) >= 0):
                raise ValueError(f"DynamicsConfig.{name} must be a finite number >= 0, got {getattr(self, name)!r}")
        if not self.gust_tau_s > 0:
            raise ValueError(f"gust_tau_s must be > 0 s, got {self.gust_tau_s!r}")
        if np.shape(self.wind_mps) != (3,) or not np.all(np.isfinite(self.wind_mps)):
            raise ValueError(f"wind_mps must be 3 finite numbers [m/s], got {self.wind_mps!r}")


def gust_step(gust: np.ndarray, config: DynamicsConfig, dt: float, rng: np.random.Generator) -> np.ndarray:
    """The first-order Gauss–Markov gust (3,) [m/s] ``dt`` later (one draw of 3 normals from ``rng``)."""
    a = math.exp(-dt / config.gust_tau_s)
    return a * gust + config.gust_sigma_mps * math.sqrt(1 - a * a) * rng.standard_normal(3)


def prepare_flight(m: mujoco.MjModel, body_id: int, prefix: str, config: DynamicsConfig,
                   contype: int = 1) -> np.ndarray:
    """Set up the quadrotor ``body_id`` (names prefixed ``prefix``) of ``m`` for dynamic flight; returns its rotor
    actuator ids. Ground contact: the frame (hub, arms, motors) collides (``contype``; the floor and obstacles
    have 1) and the rotor discs stay visual (the MJCF keeps every geom visual-only for kinematic replay, which
    this model never runs); the motor lag is ``config.motor_tau_s``."""
    for g in range(m.ngeom):
        if m.geom_bodyid[g] == body_id and not m.geom(g).name.removeprefix(prefix).startswith("rotor"):
            m.geom_contype[g], m.geom_conaffinity[g] = contype, 1
    m.body_contype[body_id] |= contype  # MuJoCo's broad phase reads these per-body unions (set at compile)
    m.body_conaffinity[body_id] |= 1
    act = np.array([m.actuator(prefix + n).id for n in names.THRUST_ACTUATORS])
    m.actuator_dynprm[act, 0] = config.motor_tau_s  # 0: the thrust follows at once (actearly)
    return act


class QuadrotorDynamics(QuadrotorPhysics):
    """The quadrotor in dynamic flight (see the module docstring)."""

    def __init__(self, config: DynamicsConfig | None = None, deployment: Deployment | None = None) -> None:
        """``deployment``: fly in its scene (its obstacles are solid: touching one is a contact)."""
        super().__init__(deployment=deployment)
        if not isinstance(config, DynamicsConfig | None):
            raise TypeError(f"dynamics must be a DynamicsConfig (motor lag, drag, wind) or None, got {config!r}")
        self.config = config or DynamicsConfig()
        m = self.model
        self._act = prepare_flight(m, self.body_id, "", self.config)
        self.thrust_max_n = float(m.actuator_ctrlrange[self._act[0], 1])
        self.dt = float(m.opt.timestep)
        self._gust = np.zeros(3)
        self.inertia = np.array(m.body_inertia[self.body_id])
        # mixer: [T, τx, τy, τz] = M · f from the rotor sites (thrust along body z) and the yaw gears
        sites = [m.site(f"thrust_{r}").id for r in names.ROTORS]
        pos = np.array([m.site_pos[s] for s in sites])
        yaw = np.array([m.actuator_gear[a, 5] for a in self._act])
        self.mixer = np.vstack([np.ones(4), pos[:, 1], -pos[:, 0], yaw])
        self.unmix = np.linalg.inv(self.mixer)
        self._wind = np.asarray(self.config.wind_mps, float)
        if self._acc.start != self._gyro.stop:
            raise ValueError("the quadrotor model must declare its accelerometer right after its gyro")
        self._imu6 = slice(self._gyro.start, self._acc.stop)  # gyro then accelerometer in sensordata
        first = int(self._act[0])  # the rotor commands, by a slice when the actuators are consecutive (faster)
        consecutive = np.array_equal(self._act, np.arange(first, first + len(self._act)))
        self._ctrl_index = slice(first, first + len(self._act)) if consecutive else self._act
        # views into MjData, which MuJoCo never reallocates: the body's velocity and its applied force
        self._v_W = self.data.qvel[self._qvel][:3]
        self._drag_W = self.data.xfrc_applied[self.body_id, :3]

    @property
    def t(self) -> float:
        return float(self.data.time)

    def reset_state(self, p_WB: np.ndarray, q_WB: np.ndarray, v_WB: np.ndarray | None = None,
                    w_WB_B: np.ndarray | None = None, t: float = 0.0) -> None:
        """Put the quadrotor in a state, rotors at hover thrust (no recompilation)."""
        mujoco.mj_resetData(self.model, self.data)
        d = self.data
        d.qpos[self._qpos] = np.concatenate([np.asarray(p_WB, float), np.asarray(q_WB, float)])
        d.qvel[self._qvel] = np.concatenate([np.zeros(3) if v_WB is None else v_WB,
                                             np.zeros(3) if w_WB_B is None else w_WB_B])
        d.time = t
        hover = self.mass * 9.81 / 4.0
        self._gust[:] = 0.0
        d.ctrl[self._act] = hover
        d.act[self.model.actuator_actadr[self._act]] = hover
        mujoco.mj_forward(self.model, d)

    def thrusts_for(self, collective_n: float, torque_B: np.ndarray) -> np.ndarray:
        """Rotor thrusts [N] for a collective thrust and body torque, clipped to the actuator range.

        Where a rotor would leave [0, thrust_max] the yaw torque gives way first, as flight stacks mix: the
        largest share of it that keeps every rotor in range with the thrust, roll and pitch as commanded (yaw,
        driven by the rotors' drag torque, has the least authority and matters least for staying in the air).
        A random yaw setpoint at 100 Hz then spins the vehicle instead of tipping it over."""
        u = np.concatenate([[collective_n], torque_B])
        f = self.unmix @ u
        if np.any((f < 0.0) | (f > self.thrust_max_n)):
            base, yaw = self.unmix[:, :3] @ u[:3], self.unmix[:, 3] * u[3]
            with np.errstate(divide="ignore", invalid="ignore"):
                room = np.where(yaw > 0, (self.thrust_max_n - base) / yaw, np.where(yaw < 0, -base / yaw, np.inf))
            over = (base + yaw > self.thrust_max_n) & (yaw > 0) | (base + yaw < 0) & (yaw < 0)
            share = min(1.0, max(0.0, float(room[over].min()))) if over.any() else 1.0
            f = base + share * yaw
        return np.clip(f, 0.0, self.thrust_max_n)

    def step(self, thrust_cmd: np.ndarray, rng: np.random.Generator | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Advance one physics step with rotor thrust commands [N]; returns the IMU of the step's start state."""
        _, gyro, acc = self.step_block(thrust_cmd, 1, rng)
        return gyro, acc

    def step_block(self, thrust_cmd: np.ndarray, n_steps: int,
                   rng: np.random.Generator | None = None) -> tuple[float, np.ndarray, np.ndarray]:
        """Advance ``n_steps`` physics steps in one MuJoCo call (thrust command, drag and wind held; the
        rotor thrusts follow the command through the motor lag at every step). Returns (t, gyro,
        accelerometer) of the last step's start state, which is what MuJoCo's sensors hold.
        """
        cmd = np.minimum(np.maximum(np.asarray(thrust_cmd, float), 0.0), self.thrust_max_n)
        t, imu = self.advance(cmd, n_steps, rng)
        return t, imu[:3].copy(), imu[3:].copy()

    def advance(self, cmd: np.ndarray, n_steps: int,
                rng: np.random.Generator | None = None) -> tuple[float, np.ndarray]:
        """``step_block`` for a (4,) float array of commands already within [0, thrust_max_n] (unchecked);
        returns (t, [gyro, accelerometer]) with the (6,) sensor values as a VIEW into MjData (valid until the
        next step: copy or combine them at once)."""
        c = self.config
        d = self.data
        d.ctrl[self._ctrl_index] = cmd
        wind = self._wind
        if c.gust_sigma_mps > 0 and rng is not None:
            self._gust = gust_step(self._gust, c, n_steps * self.dt, rng)
            wind = wind + self._gust
        np.multiply(self._v_W - wind, -c.drag_n_per_mps, out=self._drag_W)
        t_last = d.time + (n_steps - 1) * self.dt
        mujoco.mj_step(self.model, d, nstep=n_steps)
        return t_last, d.sensordata[self._imu6]

    @property
    def thrust_n(self) -> np.ndarray:
        """(4,) the rotor thrusts delivered now [N] (the motor-lag states; ``data.ctrl`` holds the commands)."""
        return self.data.act[self.model.actuator_actadr[self._act]].copy()

    def state(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(p_WB, q_WB, v_WB, w_WB_B) now."""
        q, v = self.data.qpos[self._qpos], self.data.qvel[self._qvel]
        return q[:3].copy(), q[3:7].copy(), v[:3].copy(), v[3:6].copy()

    def in_contact(self) -> bool:
        """True when the quadrotor touches anything (the floor, the room)."""
        d = self.data
        body = self.model.geom_bodyid
        return any(body[d.contact[i].geom1] == self.body_id or body[d.contact[i].geom2] == self.body_id
                   for i in range(d.ncon))


class Clearance:
    """Which vehicles of a MuJoCo model are clear of everything they could touch for a while, so that the model's
    collision detection can be skipped (``mjDSBL_CONTACT``) for a step block without changing a bit: with no contact
    found the constraint solver has nothing to do either way.

    What a vehicle can touch: the geoms welded to the world whose contact masks pair with its frame's (the floor,
    the obstacles; not the other vehicles of the model, which do not collide with it). A plane is a half-space (the
    signed distance along its normal), any other geom its world-aligned bounding box. A vehicle is a sphere about its
    body origin holding its colliding geoms (the largest vehicle's, for all). It is clear for ``horizon_s`` when that
    sphere, grown by how far the vehicle can move in that time (|v|·T + ½·a_max·T², a_max: all rotors at full
    thrust plus ``SLACK_MPS2`` for gravity, drag and gusts) and ``MARGIN_M`` and the geoms' contact margins, touches
    none of them.
    """

    MARGIN_M = 0.05
    SLACK_MPS2 = 50.0

    def __init__(self, m: mujoco.MjModel, bodies: np.ndarray, accel_max_mps2: float) -> None:
        d = mujoco.MjData(m)
        mujoco.mj_kinematics(m, d)
        weld = m.body_weldid[m.geom_bodyid]
        mine = np.isin(weld, m.body_weldid[np.asarray(bodies)]) & ((m.geom_contype | m.geom_conaffinity) > 0)
        radius = [max((float(np.linalg.norm(d.geom_xpos[g] - d.xpos[b])) + float(m.geom_rbound[g])
                       for g in np.flatnonzero(mine & (weld == m.body_weldid[b]))), default=0.0) for b in bodies]
        frame = np.flatnonzero(mine)
        c_mask = np.bitwise_or.reduce(m.geom_contype[frame]) if len(frame) else 0
        a_mask = np.bitwise_or.reduce(m.geom_conaffinity[frame]) if len(frame) else 0
        static = np.flatnonzero((weld == 0) & (((m.geom_contype & a_mask) | (m.geom_conaffinity & c_mask)) > 0))
        margin = float(m.geom_margin[frame].max(initial=0.0) + m.geom_margin[static].max(initial=0.0))
        self.radius = max(radius, default=0.0) + margin + self.MARGIN_M  # the largest vehicle's, for every one
        plane = m.geom_type[static] == mujoco.mjtGeom.mjGEOM_PLANE
        xmat = d.geom_xmat[static].reshape(-1, 3, 3)
        self._normal = xmat[plane][:, :, 2]  # (planes, 3) and their offsets along it
        self._offset = np.einsum("ij,ij->i", self._normal, d.geom_xpos[static][plane])
        aabb = m.geom_aabb[static][~plane]  # [centre (3), half sizes (3)] in the geom's frame
        rot = xmat[~plane]
        self._centre = d.geom_xpos[static][~plane] + np.einsum("nij,nj->ni", rot, aabb[:, :3])
        self._half = np.einsum("nij,nj->ni", np.abs(rot), aabb[:, 3:])
        self.accel_max = float(accel_max_mps2) + self.SLACK_MPS2

    def clear(self, p: np.ndarray, v: np.ndarray, horizon_s: float) -> np.ndarray:
        """(n,) whether each vehicle at ``p`` (n, 3) moving at ``v`` (n, 3) touches nothing within ``horizon_s``."""
        reach = self.radius + np.sqrt(np.einsum("ij,ij->i", v, v)) * horizon_s + 0.5 * self.accel_max * horizon_s ** 2
        ok = ((p @ self._normal.T - self._offset) > reach[:, None]).all(axis=1)
        if len(self._centre):
            gap = np.maximum(np.abs(p[:, None, :] - self._centre) - self._half, 0.0)
            ok &= (np.einsum("nkj,nkj->nk", gap, gap) > (reach * reach)[:, None]).all(axis=1)
        return ok


def _rows_view(a: np.ndarray, idx: np.ndarray) -> np.ndarray | None:
    """A (k, w) view of the 1-D array ``a`` at the (k, w) indices ``idx`` when each row is a consecutive run and
    the rows are evenly spaced (no copy: writes go through), else None."""
    k, w = idx.shape
    first = int(idx[0, 0])
    stride = int(idx[1, 0] - idx[0, 0]) if k > 1 else w
    if stride < w or not np.array_equal(idx, first + stride * np.arange(k)[:, None] + np.arange(w)):
        return None
    return a[first:first + stride * k].reshape(k, stride)[:, :w]


def _block_views(d: mujoco.MjData, index: dict) -> tuple[np.ndarray, ...] | None:
    """Views into a block's MjData (MuJoCo never reallocates it) of its vehicles' (k, 7) qpos, (k, 6) qvel, (k, 6)
    IMU, (k, 4) rotor commands and (k, 3) applied forces, where each is laid out evenly (as a rule); else None
    (``QuadrotorFleet`` then gathers them by index)."""
    views = [_rows_view(getattr(d, name), index[key]) for name, key in
             (("qpos", "qpos"), ("qvel", "qvel"), ("sensordata", "imu"), ("ctrl", "act"))]
    force = _rows_view(d.xfrc_applied.reshape(-1), 6 * index["body"][:, None] + np.arange(3))
    return None if any(v is None for v in views) or force is None else (*views, force)


class QuadrotorFleet:
    """``n`` quadrotors in dynamic flight, stepped together (the batched vector env's physics).

    Vehicles go in blocks of up to ``block_size``, each block ONE MuJoCo model holding its vehicles (they do not
    collide with each other: their frames have contype 2, the floor and the obstacles 1) and one MjData, so a step
    of a block is one ``mj_step`` call (``benchmarks/bench_env.py`` measures this against ``mujoco.rollout`` over
    one-vehicle datas and against block sizes: 8 a model is the fastest). Each vehicle flies exactly as
    ``QuadrotorDynamics`` (the same model edits, the same drag and motor lag): its trajectory has the same bits as
    alone until it touches something (the contact solver then works on its block's contacts together:
    rounding-level differences, measured up to 4e-14, and a touch ends an env episode). A block whose vehicles are
    all clear of the floor and the obstacles for the next calls (``Clearance``) steps with MuJoCo's collision
    detection off, which changes no bit (nothing to find) and saves about a tenth of the physics. State and
    sensors are (n, ...) arrays.
    """

    def __init__(self, n: int, config: DynamicsConfig | None = None, deployment: Deployment | None = None,
                 block_size: int = 8) -> None:
        from ._scene import VEHICLE_PREFIX, scene_model

        self.config = config or DynamicsConfig()
        self.n = int(n)
        self.blocks: list[tuple[mujoco.MjModel, mujoco.MjData, slice, dict[str, np.ndarray]]] = []
        for start in range(0, self.n, block_size):
            k = min(block_size, self.n - start)
            m = scene_model(deployment, vehicles=k)
            index = {name: [] for name in ("body", "qpos", "qvel", "act", "actadr", "imu")}
            for i in range(k):
                prefix = VEHICLE_PREFIX.format(i) if i else ""
                body = m.body(prefix + names.BODY).id
                act = prepare_flight(m, body, prefix, self.config, contype=2)
                joint = m.joint(prefix + names.ROOT_JOINT)
                gyro, acc = m.sensor(prefix + names.GYRO), m.sensor(prefix + names.ACCELEROMETER)
                if acc.adr[0] != gyro.adr[0] + 3:
                    raise ValueError("the quadrotor model must declare its accelerometer right after its gyro")
                index["body"].append(body)
                index["qpos"].append(np.arange(joint.qposadr[0], joint.qposadr[0] + 7))
                index["qvel"].append(np.arange(joint.dofadr[0], joint.dofadr[0] + 6))
                index["act"].append(act)
                index["actadr"].append(m.actuator_actadr[act])
                index["imu"].append(np.arange(gyro.adr[0], gyro.adr[0] + 6))
            index = {key: np.array(value) for key, value in index.items()}
            for key in ("qpos", "qvel", "act", "imu"):  # the whole block's, by a slice where consecutive (a rule)
                first, size = int(index[key][0, 0]), index[key].size
                whole = np.arange(first, first + size)
                index[f"{key}_all"] = slice(first, first + size) if np.array_equal(index[key].ravel(), whole) \
                    else index[key]
            d = mujoco.MjData(m)
            index["views"] = _block_views(d, index)
            self.blocks.append((m, d, slice(start, start + k), index))
        m, _, _, index = self.blocks[0]  # every block has the same scene and the same vehicle
        self._clearance = Clearance(m, index["body"], 4.0 * m.actuator_ctrlrange[index["act"][0, 0], 1]
                                    / float(m.body_subtreemass[index["body"][0]]))
        self._clear_left_s = 0.0  # how long the last clearance test still covers
        self._block_clear = np.zeros(len(self.blocks), bool)
        self.dt = float(self.blocks[0][0].opt.timestep)
        self._qpos, self._qvel = np.zeros((self.n, 7)), np.zeros((self.n, 6))  # the free joints', per vehicle
        self.p, self.q = self._qpos[:, :3], self._qpos[:, 3:]  # (views: p_WB, q_WB, v_WB, w_WB_B)
        self.v, self.w = self._qvel[:, :3], self._qvel[:, 3:]
        self.imu = np.zeros((self.n, 6))  # [gyro, accelerometer] at the start of the last step
        self._wind = np.asarray(self.config.wind_mps, float)
        self._gust = np.zeros((self.n, 3))
        body_vehicle = []
        for m, _, rows, index in self.blocks:  # which vehicle (global index) each geom of a block belongs to
            of_geom = np.full(m.ngeom, -1)
            for j, body in enumerate(index["body"]):
                of_geom[m.geom_bodyid == body] = rows.start + j
            body_vehicle.append(of_geom)
        self._geom_vehicle = body_vehicle

    def set_state(self, i: int, dynamics: QuadrotorDynamics) -> None:
        """Vehicle ``i`` takes the state of ``dynamics`` (a single vehicle just reset: pose, velocity, rotor
        commands and thrusts, no warm start, no applied force, its gust)."""
        for b, (_, d, rows, index) in enumerate(self.blocks):
            if rows.start <= i < rows.stop:
                j, src = i - rows.start, dynamics.data
                d.qpos[index["qpos"][j]] = src.qpos[dynamics._qpos]
                d.qvel[index["qvel"][j]] = src.qvel[dynamics._qvel]
                d.ctrl[index["act"][j]] = src.ctrl[dynamics._act]
                d.act[index["actadr"][j]] = src.act[dynamics.model.actuator_actadr[dynamics._act]]
                d.qacc_warmstart[index["qvel"][j]] = 0.0  # (the free joint's dofs)
                d.xfrc_applied[index["body"][j]] = 0.0
                self._gust[i] = dynamics._gust
                self._read(b)
                self._clear_left_s = 0.0  # a vehicle moved: test again
                return
        raise IndexError(f"vehicle {i} of a fleet of {self.n}")

    def advance(self, cmd: np.ndarray, n_steps: int, rngs: list | None = None) -> None:
        """``QuadrotorDynamics.advance`` for every vehicle: (n, 4) commands within the actuator range, held for
        ``n_steps`` physics steps with the drag (and gusts: ``rngs``, one generator per vehicle) of each vehicle's
        velocity now; then ``p, q, v, w`` and ``imu`` (the sensors at the start of the last step) are updated."""
        c = self.config
        wind = self._wind
        if c.gust_sigma_mps > 0 and rngs is not None:
            for i, rng in enumerate(rngs):  # each vehicle's own generator, as alone
                if rng is not None:
                    self._gust[i] = gust_step(self._gust[i], c, n_steps * self.dt, rng)
            wind = wind + self._gust
        drag = np.multiply(self.v - wind, -c.drag_n_per_mps)
        horizon = n_steps * self.dt
        if self._clear_left_s < horizon:  # a new clearance test, good for the next CLEARANCE_CALLS calls like this
            self._clear_left_s = CLEARANCE_CALLS * horizon
            clear = self._clearance.clear(self.p, self.v, self._clear_left_s)
            self._block_clear = np.logical_and.reduceat(clear, [rows.start for _, _, rows, _ in self.blocks])
        self._clear_left_s -= horizon
        for b, (m, d, rows, index) in enumerate(self.blocks):
            if (views := index["views"]) is not None:
                views[3][...] = cmd[rows]
                views[4][...] = drag[rows]
            else:
                d.ctrl[index["act_all"]] = cmd[rows].reshape(d.ctrl[index["act_all"]].shape)
                d.xfrc_applied[index["body"], :3] = drag[rows]
            if self._block_clear[b]:  # nobody can touch anything: MuJoCo's collision detection is skipped
                m.opt.disableflags |= _NO_CONTACT
            else:
                m.opt.disableflags &= ~_NO_CONTACT
            mujoco.mj_step(m, d, nstep=n_steps)
            self._read(b)

    def in_contact(self) -> np.ndarray:
        """(n,) whether each vehicle touches anything now."""
        out = np.zeros(self.n, bool)
        for (_, d, _, _), of_geom in zip(self.blocks, self._geom_vehicle, strict=True):
            if d.ncon:
                hit = of_geom[d.contact.geom[: d.ncon]].ravel()
                out[hit[hit >= 0]] = True
        return out

    def _read(self, b: int) -> None:
        _, d, rows, index = self.blocks[b]
        if (views := index["views"]) is not None:
            self._qpos[rows], self._qvel[rows], self.imu[rows] = views[:3]
            return
        k = rows.stop - rows.start
        self._qpos[rows] = d.qpos[index["qpos_all"]].reshape(k, 7)
        self._qvel[rows] = d.qvel[index["qvel_all"]].reshape(k, 6)
        self.imu[rows] = d.sensordata[index["imu_all"]].reshape(k, 6)
