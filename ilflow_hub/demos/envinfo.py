"""What a demo set needs to know about its gymnasium env: dims, state names, fps, horizon."""

from __future__ import annotations

from dataclasses import dataclass

from ilflow_hub.errors import IlflowError

# Gymnasium documents these observation layouts but does not expose names; the lists
# follow the v5 MuJoCo docs (default: current x position excluded) and Pendulum-v1.
_STATE_NAMES: dict[str, list[str]] = {
    "Pendulum": ["cos_theta", "sin_theta", "angular_velocity"],
    "InvertedPendulum": ["cart_position", "pole_angle", "cart_velocity", "pole_angular_velocity"],
    "Hopper": [
        "torso_z", "torso_angle", "thigh_angle", "leg_angle", "foot_angle",
        "torso_x_velocity", "torso_z_velocity", "torso_angular_velocity",
        "thigh_angular_velocity", "leg_angular_velocity", "foot_angular_velocity",
    ],
    "Walker2d": [
        "torso_z", "torso_angle", "thigh_angle", "leg_angle", "foot_angle",
        "thigh_left_angle", "leg_left_angle", "foot_left_angle",
        "torso_x_velocity", "torso_z_velocity", "torso_angular_velocity",
        "thigh_angular_velocity", "leg_angular_velocity", "foot_angular_velocity",
        "thigh_left_angular_velocity", "leg_left_angular_velocity", "foot_left_angular_velocity",
    ],
    "HalfCheetah": [
        "torso_z", "torso_angle", "bthigh_angle", "bshin_angle", "bfoot_angle",
        "fthigh_angle", "fshin_angle", "ffoot_angle",
        "torso_x_velocity", "torso_z_velocity", "torso_angular_velocity",
        "bthigh_angular_velocity", "bshin_angular_velocity", "bfoot_angular_velocity",
        "fthigh_angular_velocity", "fshin_angular_velocity", "ffoot_angular_velocity",
    ],
    "Reacher": [
        "cos_q1", "cos_q2", "sin_q1", "sin_q2", "target_x", "target_y",
        "q1_velocity", "q2_velocity", "fingertip_minus_target_x", "fingertip_minus_target_y",
    ],
}


@dataclass(frozen=True)
class EnvInfo:
    """Static facts about an env that a state-only dataset records."""

    id: str
    version: int | None
    state_dim: int
    action_dim: int | None
    state_names: list[str]
    fps: int
    max_episode_steps: int | None
    gymnasium_version: str


def env_info(env_id: str) -> EnvInfo:
    """Build ``env_id`` once (no rendering) and read its spaces, names, fps and horizon."""
    import gymnasium as gym
    import numpy as np

    from ilflow_hub.envs.registry import route_mujoco_warnings

    route_mujoco_warnings()
    try:
        env = gym.make(env_id)
    except gym.error.Error as e:
        raise IlflowError(f"unknown or unavailable env {env_id!r}: {e}") from e
    except Exception as e:  # a registered env whose dependencies are missing
        raise IlflowError(f"env {env_id!r} could not be created: {e}") from e
    try:
        obs_space, act_space = env.observation_space, env.action_space
        if not isinstance(obs_space, gym.spaces.Box) or len(obs_space.shape) != 1:
            raise IlflowError(f"env {env_id!r}: only flat Box observation spaces are supported, got {obs_space}")
        state_dim = int(obs_space.shape[0])
        action_dim = int(np.prod(act_space.shape)) if isinstance(act_space, gym.spaces.Box) else None
        spec = env.spec
        unwrapped = env.unwrapped
        fps = env.metadata.get("render_fps")
        if not fps and getattr(unwrapped, "dt", None):
            fps = round(1.0 / unwrapped.dt)
        base = spec.name if spec is not None else env_id.split("-v")[0]
        names = _STATE_NAMES.get(base)
        if names is None or len(names) != state_dim:
            names = [f"state_{i}" for i in range(state_dim)]
        return EnvInfo(
            id=env_id,
            version=spec.version if spec is not None else None,
            state_dim=state_dim,
            action_dim=action_dim,
            state_names=list(names),
            fps=int(fps or 30),
            max_episode_steps=spec.max_episode_steps if spec is not None else None,
            gymnasium_version=gym.__version__,
        )
    finally:
        env.close()
