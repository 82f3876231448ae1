"""A CrowdNav-style learned policy: an MLP trained with Stable-Baselines3 PPO on the env, shipped as
safetensors weights (no pickle).

Input features (:func:`features`, all in the *path frame*: x along the static map's geodesic
direction to the goal at the robot, y to its left; so one policy serves every layout):

- robot: geodesic distance still to go (clipped at 10 m, /10), straight distance to the goal (/10),
  the goal's direction (cos, sin), the robot's velocity (/v_max);
- the ``n_people`` (6) nearest perceived people, nearest first: relative position (/4 m), velocity
  (/2 m/s), clearance (/4 m, clipped at 1) and a present flag (all 0 for an empty slot);
- the 16 obstacle rays resampled into the path frame (/ray_range).

Action: a velocity in the path frame, tanh-free Gaussian mean clipped to [-1, 1] and scaled by
``v_max`` (holonomic robots only), rotated back to the world frame.

Training (:func:`train`, ``python -m agents.learned train --out runs/ppo``): PPO (a 64x64 tanh MLP,
8 envs x 256 steps per update, batch 256, 5 epochs, lr 3e-4) on the env's own reward (progress, success, collision,
discomfort: the CrowdNav family) over procedural *training* layouts only (seeds below
``scenes.splits.HELD_OUT_SEED_BASE``), robot visible in half of them and invisible in the other
half, densities 1 and 2. The exported file holds the actor network's weights (``pi.*``) and a JSON
header with the feature layout; :class:`LearnedPolicy` re-implements the forward pass in torch and
loads it with :func:`safetensors.torch.load_file`.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import numpy as np

from agents.base import Agent, RobotModel
from agents.map_knowledge import MapKnowledge

__all__ = ["FEATURE_VERSION", "DEFAULT_POLICY", "features", "feature_size", "LearnedPolicy", "PathFrameEnv", "train",
           "export_policy"]

FEATURE_VERSION = 1
N_PEOPLE = 6
N_RAYS = 16
DEFAULT_POLICY = Path(__file__).with_name("checkpoints") / "ppo_crowdnav.safetensors"
"""The shipped PPO policy (actor weights, safetensors)."""


def feature_size(n_people: int = N_PEOPLE, n_rays: int = N_RAYS) -> int:
    return 7 + 6 * n_people + n_rays


def _path_direction(field, pos: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """Unit direction ``(2,)`` down the geodesic field at ``pos`` (straight at the goal when near/flat)."""
    from agents.motion import descent_direction

    return descent_direction(field, pos[None], goal)[0]


def features(observation: dict, robot: RobotModel, field, ray_range: float = 6.0,
             n_people: int = N_PEOPLE) -> tuple[np.ndarray, np.ndarray]:
    """(feature vector ``(feature_size,)`` float32, path-frame rotation ``(2, 2)``: world = R @ frame)."""
    pos, vel, _, goal = Agent._robot_state(observation)
    e = _path_direction(field, pos, goal)
    R = np.array([[e[0], -e[1]], [e[1], e[0]]])  # columns: frame x, frame y in world coordinates
    to_frame = R.T
    togo = float(field.goal_distance(pos[None])[0])
    g = goal - pos
    gd = float(np.hypot(*g))
    gf = to_frame @ (g / max(gd, 1e-9))
    head = [min(togo, 10.0) / 10.0, min(gd, 10.0) / 10.0, gf[0], gf[1], *(to_frame @ vel / robot.v_max),
            robot.radius]
    slots, now, pvel, radii = Agent._people_now(_Shim(robot), observation)
    people = np.zeros((n_people, 6))
    if len(slots):
        rel = now - pos
        order = np.argsort(np.linalg.norm(rel, axis=1), kind="stable")[:n_people]
        for i, j in enumerate(order):
            clear = float(np.hypot(*rel[j])) - radii[j] - robot.radius
            people[i] = [*(to_frame @ rel[j] / 4.0), *(to_frame @ pvel[j] / 2.0), min(clear / 4.0, 1.0), 1.0]
    rays = np.asarray(observation["obstacle_rays"], np.float64)
    R_n = len(rays)
    theta = math.atan2(e[1], e[0])
    want = (theta + 2 * np.pi * np.arange(N_RAYS) / N_RAYS) % (2 * np.pi)
    src = want / (2 * np.pi / R_n)
    lo = np.floor(src).astype(int) % R_n
    a = src - np.floor(src)
    rays_f = (1 - a) * rays[lo] + a * rays[(lo + 1) % R_n]
    vec = np.concatenate([head, people.ravel(), np.minimum(rays_f / ray_range, 1.0)]).astype(np.float32)
    return vec, R


class _Shim:
    """Lets :meth:`Agent._people_now` run without an agent instance (it only reads ``robot.dt``)."""

    def __init__(self, robot):
        self.robot = robot


class _MLP:
    """The actor's forward pass from exported weights: tanh hidden layers, linear mean."""

    def __init__(self, tensors: dict):
        import torch

        self.torch = torch
        n = len([k for k in tensors if k.startswith("pi.hidden.") and k.endswith(".weight")])
        self.hidden = [(tensors[f"pi.hidden.{i}.weight"], tensors[f"pi.hidden.{i}.bias"]) for i in range(n)]
        self.out = (tensors["pi.mean.weight"], tensors["pi.mean.bias"])

    def __call__(self, x: np.ndarray) -> np.ndarray:
        torch = self.torch
        with torch.no_grad():
            h = torch.as_tensor(x, dtype=torch.float32)[None]
            for w, b in self.hidden:
                h = torch.tanh(h @ w.T + b)
            return (h @ self.out[0].T + self.out[1])[0].numpy().astype(np.float64)


class LearnedPolicy(Agent):
    """The PPO policy (see the module docstring); deterministic (the Gaussian's mean).

    checkpoint: a safetensors file written by :func:`export_policy` (default: the shipped one).
    map_knowledge: the static map (the path frame needs its geodesic field).
    """

    def __init__(self, robot: RobotModel | None = None, map_knowledge: MapKnowledge | None = None,
                 checkpoint: str | Path | None = None):
        super().__init__(robot)
        from testbed.errors import UserError

        if self.robot.kinematics != "holonomic":
            raise UserError("ppo: the shipped policy drives a holonomic robot; got kinematics="
                            f"{self.robot.kinematics!r}")
        if map_knowledge is None:
            raise UserError("ppo: the policy needs map knowledge (make_agent('ppo', env=env) with use_map=True)")
        self.map = map_knowledge
        path = Path(checkpoint) if checkpoint is not None else DEFAULT_POLICY
        self.header, self.net = load_policy(path)

    def act(self, observation: dict) -> np.ndarray:
        pos, _, _, goal = self._robot_state(observation)
        field = self.map.field(goal)
        x, R = features(observation, self.robot, field, self.header["ray_range"], self.header["n_people"])
        a = np.clip(self.net(x), -1.0, 1.0)
        v = R @ a * self.robot.v_max
        speed = float(np.hypot(*v))
        if speed > self.robot.v_max:
            v *= self.robot.v_max / speed
        self.plan = pos + np.arange(2)[:, None] * self.robot.dt * v
        return v.astype(np.float32)


def load_policy(path: Path) -> tuple[dict, _MLP]:
    """(header, actor) from a safetensors policy file; a UserError naming the file when unusable."""
    from safetensors import safe_open
    from safetensors.torch import load_file

    from testbed.errors import UserError

    path = Path(path)
    if not path.exists():
        raise UserError(f"{path}: no such policy file (train one: python -m agents.learned train --out DIR)")
    try:
        with safe_open(str(path), "pt") as fh:
            meta = fh.metadata() or {}
        header = json.loads(meta.get("policy", "{}"))
        tensors = load_file(str(path))
    except Exception as err:  # noqa: BLE001 - any reading error becomes one line
        raise UserError(f"{path}: not a readable policy file ({err})") from None
    if header.get("feature_version") != FEATURE_VERSION or "pi.mean.weight" not in tensors:
        raise UserError(f"{path}: policy header {header!r} does not match feature version {FEATURE_VERSION}")
    if tensors["pi.hidden.0.weight"].shape[1] != feature_size(header["n_people"]):
        raise UserError(f"{path}: input size {tensors['pi.hidden.0.weight'].shape[1]} != feature size "
                        f"{feature_size(header['n_people'])}")
    return header, _MLP(tensors)


# -- training ---------------------------------------------------------------------------------------
def path_frame_env_class():
    import gymnasium as gym
    from gymnasium import spaces

    class PathFrameEnv(gym.Wrapper):
        """A CrowdNavEnv seen through :func:`features` with path-frame actions in [-1, 1]^2 (for training)."""

        def __init__(self, env):
            super().__init__(env)
            self.robot = RobotModel.from_env(env)
            self.map = MapKnowledge.from_env(env)
            self.ray_range = env.unwrapped.config.observation.ray_range
            self.observation_space = spaces.Box(-np.inf, np.inf, (feature_size(),), np.float32)
            self.action_space = spaces.Box(-1.0, 1.0, (2,), np.float32)
            self._R = np.eye(2)

        def _feat(self, obs):
            x, self._R = features(obs, self.robot, self.map.field(np.asarray(obs["goal"], np.float64)),
                                  self.ray_range)
            return x

        def reset(self, **kw):
            obs, info = self.env.reset(**kw)
            return self._feat(obs), info

        def step(self, action):
            v = self._R @ np.clip(np.asarray(action, np.float64), -1, 1) * self.robot.v_max
            obs, r, te, tr, info = self.env.step(v.astype(np.float32))
            return self._feat(obs), r, te, tr, info

    return PathFrameEnv


def __getattr__(name):
    if name == "PathFrameEnv":
        return path_frame_env_class()
    raise AttributeError(name)


TRAIN_LAYOUTS = (("procedural:obstacle_field?seed=11", 1.0, False), ("procedural:crossing?seed=12", 2.0, True),
                 ("procedural:corridor?seed=13", 2.0, False), ("procedural:junction?seed=14", 1.0, True),
                 ("procedural:obstacle_field?seed=15", 2.0, True), ("procedural:crossing?seed=16", 1.0, False),
                 ("procedural:bottleneck?seed=17", 1.0, False), ("procedural:corridor?seed=18", 1.0, True))
"""(procedural training layout, density, robot visible) of the training envs (seeds < the held-out base)."""


def export_policy(model, path: Path, extra: dict | None = None) -> Path:
    """Write the actor of an SB3 PPO ``model`` (MlpPolicy) as safetensors with a JSON header."""
    from safetensors.torch import save_file

    net = model.policy.mlp_extractor.policy_net
    linears = [m for m in net if hasattr(m, "weight")]
    tensors = {}
    for i, lin in enumerate(linears):
        tensors[f"pi.hidden.{i}.weight"] = lin.weight.detach().clone().contiguous()
        tensors[f"pi.hidden.{i}.bias"] = lin.bias.detach().clone().contiguous()
    tensors["pi.mean.weight"] = model.policy.action_net.weight.detach().clone().contiguous()
    tensors["pi.mean.bias"] = model.policy.action_net.bias.detach().clone().contiguous()
    header = {"feature_version": FEATURE_VERSION, "n_people": N_PEOPLE, "n_rays": N_RAYS, "ray_range": 6.0,
              "activation": "tanh", **(extra or {})}
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    save_file(tensors, str(path), metadata={"policy": json.dumps(header)})
    return path


def train(out: Path, total_steps: int = 120_000, max_minutes: float = 14.0, seed: int = 0,
          max_wall_minutes: float | None = None) -> dict:
    """Train PPO on :data:`TRAIN_LAYOUTS` (one torch thread); writes ``out``/policy.safetensors,
    ``out``/curve.csv (timesteps, CPU s, mean episode return / success / collision over the last 50
    episodes) and returns the final row. Stops at ``total_steps`` or after ``max_minutes`` of this
    process's CPU time. The policy starts as a noisy path follower (action mean +0.8 along the path,
    std 0.6), so early episodes reach goals and the reward is informative from the start."""
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.vec_env import DummyVecEnv

    from testbed.env import CrowdNavEnv

    torch.set_num_threads(1)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    PathFrameEnv = path_frame_env_class()

    def maker(spec, density, visible):
        return lambda: PathFrameEnv(CrowdNavEnv(scene=spec, density=density, robot_visible=visible, time_limit=40.0))

    venv = DummyVecEnv([maker(*t) for t in TRAIN_LAYOUTS])
    venv.seed(seed)
    model = PPO("MlpPolicy", venv, n_steps=256, batch_size=256, n_epochs=5, learning_rate=3e-4, gamma=0.99,
                ent_coef=0.0, policy_kwargs={"net_arch": [64, 64], "log_std_init": -0.5}, seed=seed, device="cpu",
                verbose=0)
    with torch.no_grad():  # start as a noisy path follower (forward along the path frame's x), not at random
        model.policy.action_net.bias[:] = torch.tensor([0.8, 0.0])
    t0 = time.perf_counter()
    cpu0 = time.process_time()
    rows = []

    class Curve(BaseCallback):
        def __init__(self):
            super().__init__()
            self.episodes: list[tuple[float, bool, bool]] = []
            self.returns = np.zeros(venv.num_envs)
            self.next_row = 0

        def _on_step(self) -> bool:
            self.returns += self.locals["rewards"]
            for i, done in enumerate(self.locals["dones"]):
                if done:
                    outcome = self.locals["infos"][i].get("outcome", "")
                    self.episodes.append((self.returns[i], outcome == "success", outcome == "collision"))
                    self.returns[i] = 0.0
            if self.num_timesteps >= self.next_row and self.episodes:
                last = np.array(self.episodes[-50:], float)
                rows.append((self.num_timesteps, time.process_time() - cpu0, *last.mean(axis=0), len(self.episodes)))
                self.next_row += 4096
                write(rows)  # the curve and the policy so far: a stopped run leaves a usable file
            wall_ok = max_wall_minutes is None or time.perf_counter() - t0 < 60 * max_wall_minutes
            return wall_ok and time.process_time() - cpu0 < 60 * max_minutes  # CPU time of this process

    def write(rows):
        with open(out / "curve.csv", "w") as fh:
            fh.write("timesteps,cpu_s,return_mean50,success_rate50,collision_rate50,episodes\n")
            for r in rows:
                fh.write(",".join(f"{v:.6g}" for v in r) + "\n")
        export_policy(model, out / "policy.safetensors",
                      {"timesteps": int(model.num_timesteps), "seed": seed,
                       "train_layouts": [list(t) for t in TRAIN_LAYOUTS], "cpu_s": round(time.process_time() - cpu0, 1)})

    model.learn(total_timesteps=total_steps, callback=Curve())
    write(rows)
    return {"timesteps": int(model.num_timesteps), "cpu_s": time.process_time() - cpu0,
            "wall_s": time.perf_counter() - t0, "last": rows[-1] if rows else None}


def plot_curve(csv_path: Path, png: Path) -> None:
    """The learning curve (success / collision rate and mean return of the last 50 episodes)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    d = np.loadtxt(csv_path, delimiter=",", skiprows=1, ndmin=2)
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.2))
    axes[0].plot(d[:, 0], d[:, 3], label="success")
    axes[0].plot(d[:, 0], d[:, 4], label="collision")
    axes[0].set_ylabel("rate (last 50 episodes)")
    axes[0].legend()
    axes[1].plot(d[:, 0], d[:, 2])
    axes[1].set_ylabel("episode return (last 50)")
    for ax in axes:
        ax.set_xlabel("environment steps")
    fig.suptitle("PPO on CrowdNav (procedural training layouts)")
    fig.tight_layout()
    fig.savefig(png, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    import argparse

    p = argparse.ArgumentParser(prog="python -m agents.learned", description="train / plot the PPO policy")
    sub = p.add_subparsers(dest="cmd", required=True)
    t = sub.add_parser("train")
    t.add_argument("--out", default="runs/ppo")
    t.add_argument("--steps", type=int, default=120_000)
    t.add_argument("--max-minutes", type=float, default=14.0)
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--max-wall-minutes", type=float, default=None, help="also stop after this wall time")
    c = sub.add_parser("plot")
    c.add_argument("csv")
    c.add_argument("png")
    args = p.parse_args(argv)
    if args.cmd == "train":
        print(train(Path(args.out), args.steps, args.max_minutes, args.seed, args.max_wall_minutes))
    else:
        plot_curve(Path(args.csv), Path(args.png))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
