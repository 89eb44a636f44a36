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


class QuadrotorDynamics(QuadrotorPhysics):
    """The quadrotor in dynamic flight (see the module docstring)."""

    def __init__(self, config: DynamicsConfig | None = None, deployment: Deployment | None = None) -> None:
        """``deployment``: fly in its scene (its obstacles are solid: touching one is a contact)."""
        super().__init__(deployment=deployment)
        if not isinstance(config, DynamicsConfig | None):
            raise TypeError(f"dynamics must be a DynamicsConfig (motor lag, drag, wind) or None, got {config!r}")
        self.config = config or DynamicsConfig()
        m = self.model
        # ground contact in flight: the frame (hub, arms, motors) collides with the floor; the rotor discs stay
        # visual. The MJCF keeps every geom visual-only for kinematic replay, which this model never runs.
        for g in range(m.ngeom):
            if m.geom_bodyid[g] == self.body_id and not m.geom(g).name.startswith("rotor"):
                m.geom_contype[g], m.geom_conaffinity[g] = 1, 1
        m.body_contype[self.body_id] |= 1  # MuJoCo's broad phase reads these per-body unions (set at compile)
        m.body_conaffinity[self.body_id] |= 1
        self._act = np.array([m.actuator(n).id for n in names.THRUST_ACTUATORS])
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
        m.actuator_dynprm[self._act, 0] = self.config.motor_tau_s  # 0: the thrust follows at once (actearly)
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
            a = math.exp(-n_steps * self.dt / c.gust_tau_s)
            self._gust = a * self._gust + c.gust_sigma_mps * math.sqrt(1 - a * a) * rng.standard_normal(3)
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
