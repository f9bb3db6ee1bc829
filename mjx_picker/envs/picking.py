"""The picking / reaching environment: a brax ``Env`` over MJX kinematics.

One environment is one arm in one scene; batches come from ``jax.vmap`` (or brax's
``VmapWrapper``). The action moves the joints by a bounded increment per step
(joint-space planning [reconstruction]): continuous actions are in [-1, 1]^n and
scaled by ``max_joint_step``; the discrete variant has ``2 n + 1`` actions
(+step or -step on one joint, or stay).

Observation (``observation_size = 4 n + 4 L + ...``, see ``observation_layout``):
joint angles (n), end-effector position (3), goal position (3), goal minus end
effector (3), per-link clearance clipped to ``obs_distance_cap`` (L), and per-link
unit direction from the nearest obstacle point to the link (3 L); with
``observe_prior`` also the APF joint-space prior (n); with ``obs_rays`` also the
distances along fixed rays from the end effector and the wrist (2 x obs_rays).

An episode ends on success (end effector within ``goal_tolerance`` of the target
and no collision), on collision (any link's signed distance below zero), or after
``max_steps`` steps (then ``info["truncation"]`` is 1).

The per-episode state (joint angles, step count, path lengths, ...) lives in
``State.pipeline_state`` so brax's ``AutoResetWrapper`` restores it; the scene lives
in ``State.info["scene"]`` and stays with its environment slot.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
from brax.envs.base import Env, State
from flax import struct

from mjx_picker import geometry, potential, scenes
from mjx_picker.envs.batch import EqualByConfig
from mjx_picker._validate import check_choice, check_int_range, check_range, coerce_fields
from mjx_picker.robots import ArmKinematics, Robot, get_robot

ACTION_MODES = ("continuous", "discrete")


@dataclasses.dataclass(frozen=True)
class EnvConfig:
    """Everything that defines an environment.

    Attributes:
      robot: "citrus_arm" or "ur10".
      scene: the scene generator's config.
      reward: reward terms and APF mode.
      action_mode: "continuous" (SAC, DDPG) or "discrete" (DQN).
      max_joint_step: joint increment of a full action, in radians per step.
      max_steps: step limit of an episode.
      goal_tolerance: success radius around the target (m).
      obs_distance_cap: clearances in the observation are clipped to this (m).
      observe_prior: append the APF joint-space prior (n values, see ``potential``) to
        the observation, whatever ``reward.apf`` is; the prior is then computed every step.
      obs_rays: rays cast from the end effector and from the wrist (the base of the
        last link) in that many fixed world directions (a Fibonacci lattice); the
        distance to the first obstacle surface along each, over ``ray_range``, is
        appended (2 x obs_rays values in [0, 1]). 0: none.
      ray_range: the rays' length (m).
    """

    robot: str = "citrus_arm"
    scene: scenes.SceneConfig = scenes.CitrusTreeConfig()
    reward: potential.RewardConfig = potential.RewardConfig()
    action_mode: str = "continuous"
    max_joint_step: float = 0.05
    max_steps: int = 100
    goal_tolerance: float = 0.02
    obs_distance_cap: float = 0.5
    observe_prior: bool = False
    obs_rays: int = 0
    ray_range: float = 0.5

    def __post_init__(self):
        coerce_fields(self)
        check_choice("robot", self.robot, ("citrus_arm", "ur10"))
        check_choice("action_mode", self.action_mode, ACTION_MODES)
        check_range("max_joint_step", self.max_joint_step, 0.0, 0.5, low_inclusive=False)
        check_int_range("max_steps", self.max_steps, 1, 100_000)
        check_range("goal_tolerance", self.goal_tolerance, 0.0, 0.5, low_inclusive=False)
        check_range("obs_distance_cap", self.obs_distance_cap, 0.0, 10.0, low_inclusive=False)
        check_int_range("obs_rays", self.obs_rays, 0, 256)
        check_range("ray_range", self.ray_range, 0.0, 10.0, low_inclusive=False)
        robot = get_robot(self.robot)
        scenes.check_reachable(self.scene, robot)
        scenes.check_openings(self.scene, robot)


@struct.dataclass
class PickerState:
    """Per-episode state (brax's ``pipeline_state``).

    Attributes:
      q: (n,) joint angles.
      ee_pos: (3,) end-effector position.
      distance: end-effector-to-target distance.
      steps: steps taken in this episode.
      path_length: end-effector path length so far (m).
      joint_path_length: joint-space path length so far (rad, Euclidean).
      prior: (n,) APF joint-space prior at q (zeros unless apf="reward+prior").
    """

    q: jax.Array
    ee_pos: jax.Array
    distance: jax.Array
    steps: jax.Array
    path_length: jax.Array
    joint_path_length: jax.Array
    prior: jax.Array


def relabels_goals(config: EnvConfig) -> bool:
    """Whether steps of an env of ``config`` can be relabelled with other goals: nothing
    goal-dependent outside the observation's goal blocks and the goal reward terms (no
    APF prior observed or added to the action)."""
    return not config.observe_prior and config.reward.apf != "reward+prior"


class PickingEnv(EqualByConfig, Env):
    """Reach a target through a cluttered scene with a serial arm (brax ``Env``)."""

    def __init__(self, config: EnvConfig, name: str = "custom"):
        self.config = config
        self.name = name
        self.robot: Robot = get_robot(config.robot)
        self._ground_links = scenes.ground_links(self.robot)
        self._ray_directions = geometry.fibonacci_sphere(config.obs_rays)
        n = self.robot.num_joints
        if config.action_mode == "discrete":
            # Row k < n: +step on joint k; n <= k < 2n: -step on joint k - n; 2n: stay.
            self._discrete_table = jnp.concatenate([jnp.eye(n), -jnp.eye(n), jnp.zeros((1, n))])

    @property
    def scene_key(self):
        """What ``sample_scene`` depends on (its compiled batch is shared by this key)."""
        return ("picking", self.config.scene, self.config.robot)

    # ----- brax Env interface -------------------------------------------------
    @property
    def observation_size(self) -> int:
        return sum(size for _, size in self.observation_layout())

    @property
    def action_size(self) -> int:
        """Continuous: the action dimension; discrete: the number of actions."""
        n = self.robot.num_joints
        return 2 * n + 1 if self.discrete else n

    @property
    def backend(self) -> str:
        return "mjx"

    @property
    def discrete(self) -> bool:
        return self.config.action_mode == "discrete"

    @property
    def max_episode_steps(self) -> int:
        return self.config.max_steps

    @property
    def num_links(self) -> int:
        return self.robot.num_joints

    def observation_layout(self) -> list[tuple[str, int]]:
        """Names and sizes of the observation's consecutive blocks."""
        n, links = self.robot.num_joints, self.num_links
        layout = [("q", n), ("ee_pos", 3), ("goal_pos", 3), ("goal_minus_ee", 3),
                  ("link_clearance", links), ("link_direction", 3 * links)]
        layout += [("apf_prior", n)] if self.config.observe_prior else []
        rays = self.config.obs_rays
        return layout + ([("ee_rays", rays), ("wrist_rays", rays)] if rays else [])

    def _block(self, name: str) -> slice:
        start = 0
        for block, size in self.observation_layout():
            if block == name:
                return slice(start, start + size)
            start += size
        raise KeyError(name)

    @property
    def relabels_goals(self) -> bool:
        """Whether a stored step can be relabelled with another goal (``relabel``).

        Everything goal-dependent in it must be recomputable from the observations: not
        with the APF prior observed or added to the action (it depends on the goal).
        """
        return relabels_goals(self.config)

    def achieved_goal(self, obs: jax.Array) -> jax.Array:
        """The end-effector position an observation shows (leaves ``(..., 3)``)."""
        return obs[..., self._block("ee_pos")]

    def relabel(self, obs: jax.Array, next_obs: jax.Array, reward: jax.Array,
                goal: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
        """A stored step as if its goal had been ``goal``: ``(obs, next_obs, reward, terminal)``.

        One step (``obs``, ``next_obs`` of the observation size, ``reward`` a scalar);
        ``jax.vmap`` it over a batch. The goal blocks of both observations are rewritten,
        the reward changes by the goal terms (``potential.goal_terms``: progress and
        success, from the distances before and after the step, as ``step`` computes them),
        and the step is terminal where it collided or now reaches ``goal``. Only for an
        env with ``relabels_goals``.
        """
        cfg = self.config
        ee, goal_pos, error = self._block("ee_pos"), self._block("goal_pos"), self._block("goal_minus_ee")
        collision = jnp.min(next_obs[self._block("link_clearance")]) < 0.0

        def terms(prev_distance, distance):
            success = (distance < cfg.goal_tolerance) & ~collision
            return potential.goal_terms(cfg.reward, prev_distance, distance, success), success
        old, _ = terms(geometry.safe_norm(obs[error]), geometry.safe_norm(next_obs[error]))
        new, success = terms(geometry.safe_norm(goal - obs[ee]), geometry.safe_norm(goal - next_obs[ee]))
        reward = reward + (new["progress"] - old["progress"]) + (new["success"] - old["success"])

        def rewrite(o):
            return o.at[goal_pos].set(goal).at[error].set(goal - o[ee])
        return rewrite(obs), rewrite(next_obs), reward, (success | collision).astype(jnp.float32)

    def sample_scene(self, rng: jax.Array) -> scenes.Scene:
        return scenes.sample_scene(rng, self.config.scene, self.robot)

    def reset(self, rng: jax.Array) -> State:
        """Samples a scene from ``rng`` and starts an episode at its start pose."""
        return self.reset_to(self.sample_scene(rng))

    def reset_to(self, scene: scenes.Scene) -> State:
        """Starts an episode in a given scene (for fixed evaluation queries)."""
        kin, clearance = self.sense(scene.start_q, scene)
        distance = geometry.safe_norm(kin.ee_pos - scene.target)
        core = PickerState(
            q=scene.start_q, ee_pos=kin.ee_pos, distance=distance,
            steps=jnp.zeros((), jnp.int32), path_length=jnp.zeros(()), joint_path_length=jnp.zeros(()),
            prior=self._prior(kin, clearance, scene.target))
        zeros = jnp.zeros(())
        terms = {k: zeros for k in potential.REWARD_TERMS}
        info = self._info(scene, core, jnp.min(clearance.distance), jnp.zeros((), bool), jnp.zeros((), bool),
                          zeros)
        return State(pipeline_state=core, obs=self._obs(core, scene, clearance, kin), reward=zeros,
                     done=zeros, metrics=terms, info=info)

    def step(self, state: State, action: jax.Array) -> State:
        """Moves the joints by the action's increment and scores the new pose."""
        cfg = self.config
        core: PickerState = state.pipeline_state
        scene: scenes.Scene = state.info["scene"]
        unit_action = self._unit_action(action)
        if cfg.reward.apf == "reward+prior":
            unit_action = jnp.clip(unit_action + cfg.reward.prior_weight * core.prior, -1.0, 1.0)
        q = self.robot.clip_to_limits(core.q + cfg.max_joint_step * unit_action)
        kin, clearance = self.sense(q, scene)
        distance = geometry.safe_norm(kin.ee_pos - scene.target)
        min_distance = jnp.min(clearance.distance)
        collision = min_distance < 0.0
        success = (distance < cfg.goal_tolerance) & ~collision
        steps = core.steps + 1
        out_of_time = steps >= cfg.max_steps
        done = success | collision | out_of_time
        terms = potential.reward_terms(cfg.reward, core.distance, distance, clearance.distance,
                                       collision, success, unit_action)
        reward = sum(terms.values())
        new_core = PickerState(
            q=q, ee_pos=kin.ee_pos, distance=distance, steps=steps,
            path_length=core.path_length + geometry.safe_norm(kin.ee_pos - core.ee_pos),
            joint_path_length=core.joint_path_length + geometry.safe_norm(q - core.q),
            prior=self._prior(kin, clearance, scene.target))
        truncation = (out_of_time & ~(success | collision)).astype(jnp.float32)
        info = self._info(scene, new_core, min_distance, success, collision, truncation)
        info = {**state.info, **info}
        return state.replace(pipeline_state=new_core, obs=self._obs(new_core, scene, clearance, kin),
                             reward=reward, done=done.astype(jnp.float32), metrics=terms, info=info)

    # ----- pieces -------------------------------------------------------------
    def _unit_action(self, action: jax.Array) -> jax.Array:
        n = self.robot.num_joints
        action = jnp.asarray(action)
        if self.discrete:
            if action.shape != ():
                raise ValueError(
                    f"{self.name}: a discrete action is one integer index in [0, {2 * n + 1}), "
                    f"got an array of shape {action.shape}")
            if not jnp.issubdtype(action.dtype, jnp.integer):
                raise ValueError(f"{self.name}: a discrete action must be an integer, got {action.dtype}")
            return self._discrete_table[jnp.clip(action, 0, 2 * n)]
        if action.shape != (n,):
            raise ValueError(f"{self.name}: the action must have shape ({n},), got {action.shape}")
        # NaN actions become 0 so that a broken policy cannot poison the state.
        return jnp.clip(jnp.nan_to_num(action, nan=0.0), -1.0, 1.0)

    def sense(self, q: jax.Array, scene: scenes.Scene) -> tuple[ArmKinematics, geometry.Clearance]:
        """Kinematics at ``q`` and the clearance of every link in ``scene``."""
        kin = self.robot.kinematics(q)
        links = self.robot.link_capsules(kin.origins)
        clearance = geometry.arm_clearance(links.p0, links.p1, links.radius, scene.obstacles,
                                           self._ground_links)
        return kin, clearance

    def _prior(self, kin, clearance: geometry.Clearance, target: jax.Array) -> jax.Array:
        n = self.robot.num_joints
        if self.config.reward.apf != "reward+prior" and not self.config.observe_prior:
            return jnp.zeros((n,))
        r = self.config.reward
        f_att = potential.attractive_force(kin.ee_pos, target, r.k_att, r.d_star)
        f_rep = potential.repulsive_force(clearance.distance, clearance.direction, r.k_rep,
                                          r.influence_distance, r.rho_min)
        link_jac = jax.vmap(lambda p, l: self.robot.point_jacobian(kin, p, l))(
            clearance.link_point, jnp.arange(self.num_links))
        if r.prior_mode == "resolved_rate":
            return potential.resolved_rate_prior(
                self.robot.ee_jacobian(kin), target - kin.ee_pos, self.config.max_joint_step,
                r.prior_damping, link_jac, f_rep, r.prior_repulsion_gain)
        return potential.joint_space_prior(self.robot.ee_jacobian(kin), f_att, link_jac, f_rep)

    def _obs(self, core: PickerState, scene: scenes.Scene, clearance: geometry.Clearance,
             kin: ArmKinematics) -> jax.Array:
        cap = self.config.obs_distance_cap
        parts = [core.q, core.ee_pos, scene.target, scene.target - core.ee_pos,
                 jnp.clip(clearance.distance, -cap, cap), clearance.direction.reshape(-1)]
        if self.config.observe_prior:
            parts.append(core.prior)
        if self.config.obs_rays:
            parts.append(self.rays(kin.origins, scene).reshape(-1))
        return jnp.concatenate(parts)

    def rays(self, origins: jax.Array, scene: scenes.Scene) -> jax.Array:
        """(2, obs_rays) ray distances over ``ray_range`` from the end effector and the
        wrist, for frame origins from ``robot.fk``."""
        cfg = self.config
        hit = geometry.ray_distances(jnp.stack([origins[-1], origins[-2]]), self._ray_directions,
                                     scene.obstacles, cfg.ray_range)
        return hit / cfg.ray_range

    def _info(self, scene, core: PickerState, min_distance, success, collision, truncation) -> dict:
        return {
            "scene": scene,
            "ee_pos": core.ee_pos,
            "goal_pos": scene.target,
            "min_distance": min_distance,
            "success": success.astype(jnp.float32),
            "collision": collision.astype(jnp.float32),
            "path_length": core.path_length,
            "joint_path_length": core.joint_path_length,
            "truncation": jnp.asarray(truncation, jnp.float32),
        }
