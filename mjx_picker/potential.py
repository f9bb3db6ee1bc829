"""Artificial potential field (Khatib 1986) as reward shaping and as an action prior.

Attractive potential on the end effector (quadratic near the goal, conic beyond
``d_star`` so the force stays bounded)::

    U_att(d) = 0.5 k_att d^2                      for d <= d_star
             = k_att d_star d - 0.5 k_att d_star^2 for d >  d_star

Repulsive potential on every link with clearance ``rho`` inside the influence
distance ``rho_0``::

    U_rep(rho) = 0.5 k_rep (1/rho - 1/rho_0)^2   for rho < rho_0, else 0

with rho floored at ``rho_min`` so the potential stays finite at contact. The
action prior maps the workspace forces to joint space through the positional
Jacobians, ``tau = J_ee^T F_att + sum_l J_l^T F_rep,l`` (J_l taken at each link's
closest point), and rescales it to the action box (``prior_mode="transpose"``).

The transpose prior always has unit size, so near the goal it overshoots a tight
tolerance and circles (measured on citrus_a, 512 scenes, following the prior alone:
85 % success, all failures time-outs). ``prior_mode="resolved_rate"`` [reconstruction]
replaces the attractive part by the damped-least-squares joint step that would put the
end effector on the goal, ``J^T (J J^T + lambda^2 I)^-1 (p_goal - p_ee)`` in action
units, plus ``prior_repulsion_gain`` times the repulsive part above, scaled down only
when a component leaves [-1, 1]; it slows down as it arrives (same scenes: 98.4 %
success on citrus_a, 95.1 % on citrus_c).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from mjx_picker._validate import ConfigError, check_choice, check_range, coerce_fields

APF_MODES = ("off", "reward", "reward+prior")
PRIOR_MODES = ("transpose", "resolved_rate")
# Names of the step reward's terms, in the order ``reward_terms`` returns them.
REWARD_TERMS = ("progress", "repulsion", "collision", "success", "action_cost")


@dataclasses.dataclass(frozen=True)
class RewardConfig:
    """Reward terms and APF settings [reconstruction].

    Attributes:
      apf: "off" (plain distance progress, no repulsion), "reward" (APF shaping),
        or "reward+prior" (APF shaping and the joint-space APF action prior).
      k_att: attractive gain.
      d_star: switch distance of the attractive potential from quadratic to conic (m).
      k_rep: repulsive gain.
      influence_distance: rho_0, repulsion acts on links closer than this (m).
      rho_min: floor of the clearance inside the repulsive potential (m).
      repulsion_cap: upper bound of the summed repulsive potential per step.
      progress_scale: weight of the decrease of the attractive potential (or of the
        distance, with apf="off").
      repulsion_scale: weight of the (negative) repulsive potential.
      collision_penalty: reward added (negated) on collision.
      success_bonus: reward on reaching the target.
      action_cost_scale: weight of the mean squared action.
      prior_weight: weight of the APF prior added to the policy's action.
      prior_mode: "transpose" (Jacobian-transpose forces, unit size) or
        "resolved_rate" (damped-least-squares step to the goal plus repulsion).
      prior_damping: lambda of the damped least squares (m).
      prior_repulsion_gain: weight of the repulsive joint torques in the resolved-rate prior.
    """

    apf: str = "reward"
    k_att: float = 1.0
    d_star: float = 0.1
    k_rep: float = 0.002
    influence_distance: float = 0.1
    rho_min: float = 0.005
    repulsion_cap: float = 1.0
    progress_scale: float = 10.0
    repulsion_scale: float = 1.0
    collision_penalty: float = 10.0
    success_bonus: float = 10.0
    action_cost_scale: float = 0.01
    prior_weight: float = 0.5
    prior_mode: str = "resolved_rate"
    prior_damping: float = 0.05
    prior_repulsion_gain: float = 0.1

    def __post_init__(self):
        coerce_fields(self, "reward.")
        check_choice("reward.apf", self.apf, APF_MODES)
        check_choice("reward.prior_mode", self.prior_mode, PRIOR_MODES)
        check_range("reward.prior_damping", self.prior_damping, 0.0, 1.0, low_inclusive=False)
        check_range("reward.prior_repulsion_gain", self.prior_repulsion_gain, 0.0, 1e6)
        check_range("reward.k_att", self.k_att, 0.0, 1e6, low_inclusive=False)
        check_range("reward.d_star", self.d_star, 0.0, 10.0, low_inclusive=False)
        check_range("reward.k_rep", self.k_rep, 0.0, 1e6)
        check_range("reward.influence_distance", self.influence_distance, 0.0, 2.0, low_inclusive=False)
        check_range("reward.rho_min", self.rho_min, 0.0, self.influence_distance, low_inclusive=False,
                    high_inclusive=False)
        check_range("reward.repulsion_cap", self.repulsion_cap, 0.0, 1e6, low_inclusive=False)
        for name in ("progress_scale", "repulsion_scale", "collision_penalty", "success_bonus",
                     "action_cost_scale", "prior_weight"):
            check_range(f"reward.{name}", getattr(self, name), 0.0, 1e6)
        if self.apf == "reward+prior" and self.prior_weight == 0.0:
            raise ConfigError("reward.prior_weight must be > 0 when reward.apf='reward+prior'")


def attractive_potential(distance: jax.Array, k_att: float, d_star: float) -> jax.Array:
    """U_att of the end-effector-to-goal distance (quadratic, then conic)."""
    quad = 0.5 * k_att * distance ** 2
    conic = k_att * d_star * distance - 0.5 * k_att * d_star ** 2
    return jnp.where(distance <= d_star, quad, conic)


def repulsive_potential(clearance: jax.Array, k_rep: float, rho_0: float, rho_min: float) -> jax.Array:
    """U_rep of each link's clearance; zero beyond the influence distance."""
    rho = jnp.maximum(clearance, rho_min)
    u = 0.5 * k_rep * (1.0 / rho - 1.0 / rho_0) ** 2
    return jnp.where(clearance < rho_0, u, 0.0)


def attractive_force(ee: jax.Array, goal: jax.Array, k_att: float, d_star: float) -> jax.Array:
    """-grad U_att at the end effector: k_att (goal - ee), capped at k_att d_star."""
    delta = goal - ee
    dist = jnp.sqrt(jnp.sum(delta ** 2) + 1e-12)
    return k_att * delta * jnp.minimum(1.0, d_star / dist)


def repulsive_force(clearance: jax.Array, direction: jax.Array, k_rep: float, rho_0: float,
                    rho_min: float) -> jax.Array:
    """-grad U_rep per link: k_rep (1/rho - 1/rho_0) / rho^2 along ``direction``."""
    rho = jnp.maximum(clearance, rho_min)
    magnitude = jnp.where(clearance < rho_0, k_rep * (1.0 / rho - 1.0 / rho_0) / rho ** 2, 0.0)
    return magnitude[:, None] * direction


def joint_space_prior(ee_jacobian: jax.Array, f_att: jax.Array, link_jacobians: jax.Array,
                      f_rep: jax.Array) -> jax.Array:
    """tau = J_ee^T F_att + sum_l J_l^T F_rep,l, scaled so that max |tau_i| <= 1.

    Args:
      ee_jacobian: (3, n).
      f_att: (3,).
      link_jacobians: (L, 3, n), at each link's closest point to its obstacle.
      f_rep: (L, 3).
    """
    tau = ee_jacobian.T @ f_att + jnp.einsum("lkn,lk->n", link_jacobians, f_rep)
    scale = jnp.maximum(jnp.max(jnp.abs(tau)), 1e-6)
    return tau / scale


def resolved_rate_prior(ee_jacobian: jax.Array, error: jax.Array, step: float, damping: float,
                        link_jacobians: jax.Array, f_rep: jax.Array, repulsion_gain: float) -> jax.Array:
    """Damped-least-squares step towards the goal plus repulsion, in action units.

    ``dq = J^T (J J^T + damping^2 I)^-1 error / step + repulsion_gain sum_l J_l^T F_rep,l``,
    divided by ``max |dq_i|`` only where that exceeds 1.

    Args:
      ee_jacobian: (3, n).
      error: (3,) goal minus end effector (m).
      step: joint increment of a unit action (rad).
      damping: lambda (m).
      link_jacobians: (L, 3, n).
      f_rep: (L, 3).
      repulsion_gain: weight of the repulsive torques.
    """
    jjt = ee_jacobian @ ee_jacobian.T + damping ** 2 * jnp.eye(3, dtype=ee_jacobian.dtype)
    dq = ee_jacobian.T @ jnp.linalg.solve(jjt, error) / step
    tau = dq + repulsion_gain * jnp.einsum("lkn,lk->n", link_jacobians, f_rep)
    return tau / jnp.maximum(1.0, jnp.max(jnp.abs(tau)))


def reward_terms(config: RewardConfig, prev_distance: jax.Array, distance: jax.Array,
                 clearance: jax.Array, collision: jax.Array, success: jax.Array,
                 action: jax.Array) -> dict[str, jax.Array]:
    """The step reward as named terms; the reward is their sum.

    Args:
      config: weights and APF settings.
      prev_distance, distance: end-effector-to-goal distance before and after the step.
      clearance: (L,) per-link clearance after the step.
      collision, success: booleans after the step.
      action: the action in [-1, 1] units (after any prior).
    """
    if config.apf == "off":
        repulsion = jnp.zeros(())
    else:
        u_rep = repulsive_potential(clearance, config.k_rep, config.influence_distance, config.rho_min)
        repulsion = -jnp.minimum(jnp.sum(u_rep), config.repulsion_cap)
    goal = goal_terms(config, prev_distance, distance, success)
    return {
        "progress": goal["progress"],
        "repulsion": config.repulsion_scale * repulsion,
        "collision": -config.collision_penalty * collision.astype(jnp.float32),
        "success": goal["success"],
        "action_cost": -config.action_cost_scale * jnp.mean(action ** 2),
    }


def goal_terms(config: RewardConfig, prev_distance: jax.Array, distance: jax.Array,
               success: jax.Array) -> dict[str, jax.Array]:
    """The terms of ``reward_terms`` that depend on the goal: ``progress`` and ``success``.

    The others (repulsion, collision, action cost) depend on the arm's poses and the
    action alone, so a stored step relabelled with another goal changes by these two.
    """
    if config.apf == "off":
        progress = prev_distance - distance
    else:
        progress = (attractive_potential(prev_distance, config.k_att, config.d_star)
                    - attractive_potential(distance, config.k_att, config.d_star)) / config.d_star
    return {"progress": config.progress_scale * progress,
            "success": config.success_bonus * success.astype(jnp.float32)}
