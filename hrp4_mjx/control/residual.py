"""Energy-based disturbance observer on the LIP (report sec. 5.1, eq. 19-25).

The report's observer is *not* a generalised-momentum observer on the full robot: it
watches the (eta^2-scaled) kinetic energy of the LIP CoM, so it needs only the CoM
position/velocity and the ZMP; joint torques, contact wrenches, qvel, the mass matrix and
the bias forces do not enter. With p_c the CoM, p_z the ZMP, eta = sqrt(g/h):

  (19) LIP model        p_c'' = eta^2 (p_c - p_z) - g e_z
  (20) energy           E = |p_c'|^2 / (2 eta^2)                           [m^2]
  (21) model power      P = (1/eta^2) p_c'^T p_c''_model
                          = p_c'^T (p_c - p_z) - (g/eta^2) z_c'            [m^2/s]
  (22) residual         r = G (E(t) - int_0^t (P + r) dtau - E(0))         [m^2/s]
  (23)                  r' = G (E' - P - r) = G (n - r)
  (24)                  r(s) = G / (G + s) n(s)
  (25) Tustin           int_{t_{k-1}}^{t_k} f dtau ~ dt/2 (f_{k-1} + f_k)

Eq. (21) in the report reads "- g/eta^2 y_c"; differentiating (20) along (19) gives the
vertical *velocity* z_c' there (a typo in the report), which is what is implemented. Note
g/eta^2 = h, so the vertical term is z_c' (z_c - z_z - h): zero while the CoM keeps the
LIP height.

n = E' - P is the part of the CoM power the LIP does not explain. With the *measured* ZMP
(from contact forces) and an external force F on a robot of mass m, the true CoM motion
is p_c'' = eta^2 (p_c - p_z) - g e_z + F/m, so n = p_c'^T F / (m eta^2): the external
power scaled by 1/(m eta^2). A gravity tilt (slope) acts the same way with F = m dg.
Spikes in nominal walking come from what the LIP neglects (angular momentum, contact
switches): the sliding window below rejects them.

Discrete update (derived from (22) with (25), the integral accumulated by trapezoids and
r_k solved from its own implicit appearance; subtracting (22) at t_{k-1} from t_k):

  r_k - r_{k-1} = G [ (E_k - E_{k-1}) - dt/2 (P_k + P_{k-1}) - dt/2 (r_k + r_{k-1}) ]
  =>  r_k = [ (1 - a) r_{k-1} + G ((E_k - E_{k-1}) - dt/2 (P_k + P_{k-1})) ] / (1 + a),
      a = G dt / 2.

This is the bilinear (Tustin) transform of G/(s+G) with the energy increment taken
exactly; it is algebraically identical to accumulating the integral of (22), but keeps
only increments (no growing integral in float32). It is stable for every G dt > 0 (pole
beta = (1-a)/(1+a) in (-1, 1)); forward Euler's pole 1 - G dt oscillates for G dt > 1 and
diverges for G dt > 2, and the DESIGN's G = 100 at dt = 0.01 s is already G dt = 1
(beta = 1/3 there, vs e^{-G dt} = 0.37). For a constant n0 from k = 0 the response is
r_k = n0 (1 - beta^k) (continuous: n0 (1 - e^{-G t}); beta = e^{-G dt} + O((G dt)^3)).

Detection ("flagged"): disturbance when |r| > threshold on each of the last `window`
ticks (a persistence / debounce rule, i.e. min over the window of |r| > threshold). It
rises exactly window - 1 ticks after the first tick of a run above threshold, and a
spike shorter than `window` ticks never flags, whatever its amplitude (a mean over the
window would let a tall short spike through). It drops on the first tick at or below
threshold. Implemented as a saturating counter of consecutive exceedances, which is
exactly that rule with O(1) state.

Magnitudes: with the report's 1/eta^2 scaling, r is small: a 100 N push on HRP-4
(m = 38 kg, eta^2 = g/h = 12.9 1/s^2) with the CoM moving at 0.3 m/s along it gives
n ~ 0.06 m^2/s, so the threshold has to be calibrated in these units (m^2/s) on nominal
walks; the DESIGN's "threshold ~ 1" suits an unscaled energy (r eta^2, m^2/s^3).

The LIP force observer (kind "force", not the report's): the same first-order filter on
the horizontal CoM momentum instead of the energy. With Q = p_c'_xy and the LIP's rate
P = eta^2 (p_c - p_z)_xy, r' = G (Q' - P - r) gives r(s) = G/(G+s) F_xy(s)/m: the
horizontal external force per unit mass, in m/s^2, whatever the CoM velocity. The energy
residual sees the push's power p_c'^T F, so a push across the CoM's velocity barely moves
it: measured on HRP-4's nominal straight walk, a 1-tick 400 N torso push peaks at |r| =
0.0025 m^2/s in the worst direction and phase, below the quiet walk's own 0.0115, while
the force residual's smallest peak at 300 N is 5.1 m/s^2 against the quiet walk's 1.14
(docs/push_detector.md). A 1-tick push is an impulse, so |r| jumps by G dv / (1 + G dt / 2)
on the push's tick and decays by the pole beta within a few ticks: the force observer
flags with a window of 1 tick. Both kinds share the discrete update below (vector Q, P, r
for the force kind); the flag is on |r| (the Euclidean norm for the force kind).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from hrp4_mjx.control.config import ControllerConfig


@struct.dataclass
class ResidualParams:
    """Observer parameters. All leaves are traced scalars except the static `window`."""

    gain: jax.Array | float  # G, 1/s (observer bandwidth)
    threshold: jax.Array | float  # on |r|: m^2/s (energy), m/s^2 (force)
    eta: jax.Array | float  # LIP natural frequency sqrt(g/h), 1/s
    g: jax.Array | float  # gravity, m/s^2 (along -z in the LIP model)
    window: int = struct.field(pytree_node=False, default=5)  # ticks, static, >= 1
    kind: str = struct.field(pytree_node=False, default="energy")  # "energy" (report) or "force"


@struct.dataclass
class ResidualInputs:
    """What a control tick measures for the observer (one robot; world frame)."""

    com_pos: jax.Array  # (3,) m, CoM position p_c
    com_vel: jax.Array  # (3,) m/s, CoM velocity p_c'
    zmp: jax.Array  # (3,) m, ZMP p_z (measured from contact forces: TickInfo.zmp_measured)


@struct.dataclass
class ResidualState:
    """Observer memory for one robot: () for the energy kind, (2,) for the force kind."""

    quantity: jax.Array  # Q at the previous tick: E, m^2 (eq. 20); p_c'_xy, m/s
    model_rate: jax.Array  # the LIP's dQ/dt at the previous tick: P, m^2/s (eq. 21); m/s^2
    r: jax.Array  # residual at the previous tick: m^2/s; m/s^2
    count: jax.Array  # () int32, consecutive ticks with |r| > threshold, saturated at window
    primed: jax.Array  # () bool, energy/power hold a real previous tick


KINDS = ("energy", "force")


def make_residual_params(cfg: ControllerConfig, gain: float = 100.0, threshold: float = 1.0,
                         window: int = 5, kind: str = "energy") -> ResidualParams:
    """Params with the controller's LIP (eta, g); defaults are the DESIGN's G, threshold."""
    if not (isinstance(window, int) and window >= 1):
        raise ValueError(f"window must be an int >= 1, got {window!r}")
    if not gain > 0:
        raise ValueError(f"gain must be > 0, got {gain!r}")
    if kind not in KINDS:
        raise ValueError(f"observer kind {kind!r}: choose one of {KINDS}")
    return ResidualParams(gain=float(gain), threshold=float(threshold), eta=float(cfg.eta),
                          g=float(cfg.g), window=window, kind=kind)


def lip_energy(params: ResidualParams, com_vel: jax.Array) -> jax.Array:
    """Eq. (20): E = |p_c'|^2 / (2 eta^2); com_vel (..., 3) m/s -> (...) m^2."""
    return 0.5 * jnp.sum(com_vel * com_vel, axis=-1) / params.eta**2


def lip_power(params: ResidualParams, com_pos: jax.Array, com_vel: jax.Array,
              zmp: jax.Array) -> jax.Array:
    """Eq. (21), the LIP's dE/dt: p_c'^T (p_c - p_z) - (g/eta^2) z_c'; (..., 3) -> (...) m^2/s."""
    return (jnp.sum(com_vel * (com_pos - zmp), axis=-1)
            - params.g / params.eta**2 * com_vel[..., 2])


def lip_force_rate(params: ResidualParams, com_pos: jax.Array, zmp: jax.Array) -> jax.Array:
    """The LIP's horizontal CoM acceleration eta^2 (p_c - p_z)_xy (eq. 19); (..., 3) -> (..., 2) m/s^2."""
    return params.eta**2 * (com_pos - zmp)[..., :2]


def observed(params: ResidualParams, inputs: ResidualInputs):
    """(Q, the LIP's dQ/dt) of the observer's kind at one tick: (E, P) () or (p_c'_xy,
    eta^2 (p_c - p_z)_xy) (2,)."""
    if params.kind == "force":
        return inputs.com_vel[..., :2], lip_force_rate(params, inputs.com_pos, inputs.zmp)
    return (lip_energy(params, inputs.com_vel),
            lip_power(params, inputs.com_pos, inputs.com_vel, inputs.zmp))


def init_residual(params: ResidualParams, inputs: ResidualInputs | None = None) -> ResidualState:
    """Observer at rest (r = 0, no flag).

    With `inputs` (the measurement at t_0) it is primed: E(0), P(0) are taken from them
    and the first `residual_step` already integrates [t_0, t_1]. Without, the first step
    only records its inputs and returns r = 0 (convenient where no measurement exists at
    reset). dtype follows inputs.com_vel (float32 without inputs).
    """
    if inputs is None:
        zero = jnp.zeros((2,) if params.kind == "force" else (), jnp.float32)
        return ResidualState(quantity=zero, model_rate=zero, r=zero, count=jnp.zeros((), jnp.int32),
                             primed=jnp.zeros((), bool))
    quantity, rate = observed(params, inputs)
    return ResidualState(quantity=quantity, model_rate=rate, r=jnp.zeros_like(quantity),
                         count=jnp.zeros((), jnp.int32), primed=jnp.ones((), bool))


def residual_magnitude(r: jax.Array) -> jax.Array:
    """|r|: the absolute value of the energy residual (), the norm of the force residual (2,)."""
    return jnp.abs(r) if r.ndim == 0 else jnp.linalg.norm(r, axis=-1)


def window_flag(params: ResidualParams, count: jax.Array, r: jax.Array):
    """Sliding-window detection: (count () int32, r) -> (count, flagged () bool).

    flagged <=> |r| > threshold on each of the last `params.window` ticks.
    """
    above = residual_magnitude(r) > params.threshold
    count = jnp.where(above, jnp.minimum(count + 1, params.window), 0).astype(jnp.int32)
    return count, count >= params.window


def residual_step(params: ResidualParams, state: ResidualState, inputs: ResidualInputs,
                  dt: jax.Array | float):
    """One observer tick (Tustin discretisation of eq. 22-23, see the module docstring).

    Args:
      params: ResidualParams.
      state: ResidualState from the previous tick (or init_residual).
      inputs: ResidualInputs at t_k (com_pos, com_vel, zmp, each (3,)).
      dt: t_k - t_{k-1}, s (the control tick, 0.01 s).
    Returns:
      (state, r, flagged () bool): r () m^2/s, signed (energy); (2,) m/s^2 (force).
    """
    quantity, rate = observed(params, inputs)
    a = 0.5 * params.gain * dt
    drive = (quantity - state.quantity) - 0.5 * dt * (rate + state.model_rate)
    r = ((1.0 - a) * state.r + params.gain * drive) / (1.0 + a)
    r = jnp.where(state.primed, r, jnp.zeros_like(r))
    count, flagged = window_flag(params, state.count, r)
    new = ResidualState(quantity=quantity, model_rate=rate, r=r, count=count,
                        primed=jnp.ones((), bool))
    return new, r, flagged


def inputs_from_tick(info) -> ResidualInputs:
    """ResidualInputs from a controller.TickInfo (measured CoM and ZMP of that tick)."""
    return ResidualInputs(com_pos=info.com_pos, com_vel=info.com_vel, zmp=info.zmp_measured)
