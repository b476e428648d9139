"""A rotor-level quadrotor in MuJoCo, flown by a PX4-style rate controller.

The model is an MJCF string generated here (`mjcf`): per drone a free rigid body with the
airframe's mass and principal inertia, and four rotor sites, each driven by a MuJoCo
actuator whose gear turns its control (the rotor's thrust, N) into a force along the body's
+z at the rotor and a reaction torque ±κ·thrust about it. MuJoCo integrates the rigid-body
dynamics (RK4, contacts off: the arena's rules end an episode before anything touches).

What runs in Python around each MuJoCo step (`physics_dt`, 2 ms):

- the rate controller (every `control_every` steps, 500 Hz): filtered gyro → normalized
  torques → mixer → rotor thrust fractions t_i → speed commands ω_cmd = ω_max √t_i (PX4's
  thrust model linearization, THR_MDL_FAC = 1, ideal);
- motors: first order on the rotor speed, τ_up or τ_down, exact for the step (the command
  lies in [idle, max], so the speed does too); the step's thrust is k_f times the exact mean
  of ω² over it, the reaction torque κ times that thrust;
- drag, applied as a world-frame force at the centre of mass (`xfrc_applied`, not MuJoCo's
  fluid model, so its law is the documented one): rotor drag −Σ|ω_i| c v⊥ (linear, RotorS's
  model) plus quadratic body drag −½ ρ C_D A |v| v per body axis.

Conventions are the project's: world ENU (MuJoCo's z up), body FLU, quaternion (w, x, y, z)
body → world (MuJoCo's own free-joint order), CTBR as mass-normalized collective thrust T
(m/s², body +z) and body rates (rad/s, FLU). MuJoCo's free-joint angular velocity is already
in the body frame.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

from agilepe.transfer.params import PlantConfig
from agilepe.transfer.rate_controller import Mixer, RateController


def mjcf(cfg: PlantConfig, n: int = 1, gravity: float = 9.81) -> str:
    """The MJCF model of `n` drones (bodies `drone0` …, actuators `drone{k}_rotor{i}`)."""
    if n < 1:
        raise ValueError(f"n = {n} drones: need at least one")
    a = cfg.airframe
    ixx, iyy, izz = a.inertia
    bodies, actuators = [], []
    for k in range(n):
        sites = "\n".join(
            f'      <site name="drone{k}_rotor{i}" pos="{x:.6g} {y:.6g} {z:.6g}" size="0.02"/>'
            for i, (x, y, z) in enumerate(a.rotor_positions)
        )
        bodies.append(
            f'    <body name="drone{k}" pos="{3 * k} 0 1">\n'
            f'      <freejoint name="drone{k}_joint"/>\n'
            f'      <inertial pos="0 0 0" mass="{a.mass:.6g}" '
            f'diaginertia="{ixx:.6g} {iyy:.6g} {izz:.6g}"/>\n'
            f'      <geom type="box" size="0.05 0.05 0.03" mass="0"/>\n'
            f"{sites}\n"
            "    </body>"
        )
        actuators += [
            f'    <general name="drone{k}_rotor{i}" site="drone{k}_rotor{i}" '
            f'gear="0 0 1 0 0 {s * a.moment_constant:.6g}" ctrllimited="true" '
            f'ctrlrange="0 {a.rotor_thrust_max:.6g}"/>'
            for i, s in enumerate(a.spin)
        ]
    return (
        '<mujoco model="agilepe_quadrotor">\n'
        f'  <option timestep="{cfg.physics_dt:.6g}" integrator="RK4" '
        f'gravity="0 0 {-gravity:.6g}">\n'
        '    <flag contact="disable"/>\n'
        "  </option>\n"
        "  <worldbody>\n" + "\n".join(bodies) + "\n  </worldbody>\n"
        "  <actuator>\n" + "\n".join(actuators) + "\n  </actuator>\n"
        "</mujoco>\n"
    )


class MujocoPlant:
    """N rotor-level quadrotors in one MuJoCo world, each behind a PX4-style rate loop."""

    def __init__(
        self, cfg: PlantConfig | None = None, n: int = 1, gravity: float = 9.81, seed: int = 0
    ):
        self.cfg = cfg = cfg or PlantConfig()
        self.n, self.gravity = n, gravity
        self.model = mujoco.MjModel.from_xml_string(mjcf(cfg, n, gravity))
        self.data = mujoco.MjData(self.model)
        a = cfg.airframe
        self.airframe = a
        self.mixer = Mixer(a)
        self.controller = RateController(cfg.rate_control, n, seed)
        self._body = np.array([self.model.body(f"drone{k}").id for k in range(n)])
        self._rotor_thrust_max = a.rotor_thrust_max
        self._spin_drag = a.rotor_drag
        self._quad_drag = 0.5 * a.air_density * np.asarray(a.drag_area)
        h = cfg.physics_dt
        taus = (a.motor_tau_up, a.motor_tau_down)
        self._motor_factors = (
            tuple(math.exp(-h / t) for t in taus),
            tuple(t / h * (1.0 - math.exp(-h / t)) for t in taus),
            tuple(t / (2.0 * h) * (1.0 - math.exp(-2.0 * h / t)) for t in taus),
        )
        """Per (up, down): e^{−h/τ}, and the factors of the mean of ω² over a step."""
        q0, v0 = self.model.jnt_qposadr[0], self.model.jnt_dofadr[0]
        if self.model.njnt != n or q0 != 0 or v0 != 0:
            raise RuntimeError("the model must hold exactly one free joint per drone")
        self._q = self.data.qpos.reshape(n, 7)  # views: one free joint per drone, in order
        self._v = self.data.qvel.reshape(n, 6)
        self.reset(np.array([[3.0 * k, 0.0, 1.0] for k in range(n)]))

    # ----- state --------------------------------------------------------------------------

    def reset(
        self,
        pos: np.ndarray,
        quat: np.ndarray | None = None,
        vel: np.ndarray | None = None,
        rotor_speed: np.ndarray | None = None,
    ) -> None:
        """Drones at poses (N, 3) / (N, 4), velocity (N, 3) (zero), body rates zero, rotors at
        `rotor_speed` (N, 4) (hover), commanded to hover; time 0."""
        n = self.n
        pos = np.asarray(pos, np.float64)
        quat = np.tile([1.0, 0, 0, 0], (n, 1)) if quat is None else np.asarray(quat, np.float64)
        for name, x, k in (("pos", pos, 3), ("quat", quat, 4)):
            if x.size != n * k:
                raise ValueError(f"{name} must hold {n} × {k} values, got shape {x.shape}")
        quat = quat.reshape(n, 4) / np.linalg.norm(quat.reshape(n, 4), axis=-1, keepdims=True)
        mujoco.mj_resetData(self.model, self.data)
        self._q[:, :3], self._q[:, 3:] = pos, quat
        if vel is not None:
            self._v[:, :3] = np.asarray(vel, np.float64).reshape(n, 3)
        hover = self.hover_rotor_speed()
        self.rotor_speed = np.full((n, 4), hover) if rotor_speed is None else np.array(rotor_speed)
        self.collective = np.full(n, self.airframe.hover_thrust(self.gravity))
        self.rate_sp = np.zeros((n, 3))
        self.armed = np.ones(n, bool)
        self.controller.reset(np.zeros((n, 3)))
        self._sat = (np.zeros((n, 3), bool), np.zeros((n, 3), bool))
        self._cmd_speed = self.rotor_speed.copy()
        self._steps = 0
        mujoco.mj_forward(self.model, self.data)

    def hover_rotor_speed(self) -> float:
        """Rotor speed (rad/s) at which the four rotors carry the weight."""
        a = self.airframe
        return math.sqrt(a.mass * self.gravity / (4 * a.thrust_coefficient))

    @property
    def time(self) -> float:
        """Simulated time (s) since the reset."""
        return self._steps * self.cfg.physics_dt

    @property
    def pos(self) -> np.ndarray:
        """Positions (N, 3), m, world ENU."""
        return self._q[:, :3].copy()

    @property
    def quat(self) -> np.ndarray:
        """Attitudes (N, 4), (w, x, y, z), body → world."""
        return self._q[:, 3:].copy()

    @property
    def vel(self) -> np.ndarray:
        """Velocities (N, 3), m/s, world frame."""
        return self._v[:, :3].copy()

    @property
    def omega(self) -> np.ndarray:
        """Body rates (N, 3), rad/s, FLU body frame."""
        return self._v[:, 3:].copy()

    @property
    def rotor_thrust(self) -> np.ndarray:
        """Thrust of every rotor (N, 4), N."""
        return self.airframe.thrust_coefficient * self.rotor_speed**2

    @property
    def thrust(self) -> np.ndarray:
        """Mass-normalized collective rotor thrust (N,), m/s²: what the drone's T is now."""
        return self.rotor_thrust.sum(axis=1) / self.airframe.mass

    # ----- commands -----------------------------------------------------------------------

    def command_px4(self, k: int, collective: float, rates: np.ndarray) -> None:
        """Drone k's setpoint as PX4 takes it: normalized collective thrust in [0, 1] (of all
        rotors at full thrust) and body rates (rad/s, FLU)."""
        self.collective[k] = float(np.clip(collective, 0.0, 1.0))
        self.rate_sp[k] = np.asarray(rates, np.float64)

    def command(self, k: int, thrust: float, rates: np.ndarray) -> None:
        """Drone k's CTBR setpoint: mass-normalized thrust T (m/s²) and body rates (rad/s,
        FLU), through an exactly calibrated hover thrust."""
        self.command_px4(k, thrust * self.airframe.mass / (4 * self._rotor_thrust_max), rates)

    def disarm(self, k: int) -> None:
        """Stop drone k's motors (they spin down with τ_down; the controller is bypassed)."""
        self.armed[k] = False

    # ----- physics --------------------------------------------------------------------------

    def step(self, steps: int = 1) -> None:
        """Advance `steps` physics steps (rate loop, motors, drag, MuJoCo)."""
        d, every = self.data, self.cfg.control_every
        kf, e1, f1, f2 = self.airframe.thrust_coefficient, *self._motor_factors
        for _ in range(steps):
            if self._steps % every == 0:
                self._control()
            # Motors: exact first-order response over the step toward the held command, and
            # the exact mean of ω² over it, so the thrust impulse of each step is exact.
            c = self._cmd_speed
            delta = self.rotor_speed - c
            up = c > self.rotor_speed
            k1, k2, k3 = (np.where(up, f[0], f[1]) for f in (e1, f1, f2))
            d.ctrl[:] = (kf * (c * c + 2.0 * c * delta * k2 + delta * delta * k3)).reshape(-1)
            self.rotor_speed = c + delta * k1
            self._drag()
            mujoco.mj_step(self.model, d)
            self._steps += 1

    def _control(self) -> None:
        """One rate-loop update: rotor speed commands from the setpoints."""
        a = self.airframe
        torque = self.controller.update(self.rate_sp, self.omega, *self._sat)
        t, sat_pos, sat_neg = self.mixer(self.collective, torque)
        self._sat = (sat_pos, sat_neg)
        idle = a.rotor_speed_idle
        speed = np.maximum(a.rotor_speed_max * np.sqrt(t), idle)
        self._cmd_speed = np.where(self.armed[:, None], speed, 0.0)

    def _drag(self) -> None:
        """Rotor and body drag as world-frame forces at each centre of mass."""
        v_b, f_w, q_inv = np.zeros(3), np.zeros(3), np.zeros(4)
        for k, body in enumerate(self._body):
            # MuJoCo's own quaternion routines: NumPy on 3-vectors costs more than the physics.
            mujoco.mju_negQuat(q_inv, self._q[k, 3:])
            mujoco.mju_rotVecQuat(v_b, self._v[k, :3], q_inv)
            f_b = -self._quad_drag * np.abs(v_b) * v_b
            f_b[:2] -= self._spin_drag * float(self.rotor_speed[k].sum()) * v_b[:2]
            mujoco.mju_rotVecQuat(f_w, f_b, self._q[k, 3:])
            self.data.xfrc_applied[body, :3] = f_w


def rotate(quat: np.ndarray, v: np.ndarray, inverse: bool = False) -> np.ndarray:
    """Vectors (N, 3) rotated by unit quaternions (N, 4), (w, x, y, z) (body → world), or by
    their inverses."""
    w, u = quat[:, :1], quat[:, 1:] * (-1.0 if inverse else 1.0)
    t = 2.0 * _cross(u, v)
    return v + w * t + _cross(u, t)


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cross product of (N, 3) arrays (np.cross costs several times more here)."""
    return np.stack(
        [
            a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1],
            a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2],
            a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0],
        ],
        -1,
    )
