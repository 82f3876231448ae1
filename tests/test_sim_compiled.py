"""The compiled pair kernel (numba) gives the numpy kernel's bytes, kernel by kernel and for a whole run."""

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from testbed.sim.steering import NeighbourList, SocialForceParams, pedestrian_pair_forces

pytest.importorskip("numba")

ROOT = Path(__file__).resolve().parents[1]


def _crowd(rng: np.random.Generator, n: int, side: float):
    x = rng.uniform(0.0, side, (n, 2))
    v = rng.normal(0.0, 0.8, (n, 2))
    v[rng.random(n) < 0.1] = 0.0  # some standing
    heading = rng.normal(size=(n, 2))
    heading /= np.linalg.norm(heading, axis=1, keepdims=True)
    x[1] = x[0]  # coincident centres
    heading[2] = 0.0  # no heading (zero products: signed zeros through the minimums)
    return x, v, heading, rng.uniform(0.2, 0.3, n)


@pytest.mark.parametrize("params", [
    SocialForceParams(),
    SocialForceParams(anticipation=0.0),
    SocialForceParams(evasion=0.0, anisotropy=1.0),
    SocialForceParams(ped_strength=5.0, ped_range=0.3, cutoff=1.2, anisotropy=0.0, evasion=0.7),
])
@pytest.mark.parametrize("sided", [False, True])
def test_compiled_pairs_are_the_numpy_bytes(params, sided):
    rng = np.random.default_rng(7)
    for trial in range(20):
        n = int(rng.integers(2, 120))
        x, v, heading, r = _crowd(rng, n, side=float(rng.uniform(2.0, 12.0)))
        sides = np.where(rng.random(n) < 0.5, 1.0, -1.0) if sided else None
        nl = NeighbourList(x, r, n, params.cutoff + 0.5, sides=sides)
        numpy_acc = pedestrian_pair_forces(nl, x, v, heading, params, compiled=False)
        compiled_acc = pedestrian_pair_forces(nl, x, v, heading, params, compiled=True)
        assert compiled_acc.shape == (n, 2)
        assert compiled_acc.tobytes() == numpy_acc.tobytes(), f"trial {trial}: max diff {np.abs(compiled_acc - numpy_acc).max()}"


_RUN = """
import numpy as np, sys
from testbed.experiments.bench_sim import bench_scene
from testbed.sim import SimConfig, Simulator
sim = Simulator(bench_scene(200), seed=3, config=SimConfig(record=False))  # dense: overlaps to separate
out = [np.concatenate([s.positions, s.velocities], 1).ravel() for s in (sim.step() for _ in range(30))]
sys.stdout.buffer.write(np.concatenate(out).tobytes())
"""


def test_a_run_is_the_same_with_and_without_the_compiled_kernel():
    runs = []
    for flag in ("1", "0"):
        env = {**os.environ, "PYTHONPATH": str(ROOT), "TESTBED_SIM_NUMBA": flag}
        runs.append(subprocess.run([sys.executable, "-c", _RUN], env=env, cwd=ROOT, check=True,
                                   capture_output=True).stdout)
    assert len(runs[0]) > 0 and runs[0] == runs[1]


def test_compiled_clearance_is_the_numpy_bytes():
    from testbed.scene import Bounds, Circle, Rectangle, Scene
    from testbed.sim.clearance import ClearanceField

    scene = Scene("clearance", Bounds(0.0, 0.0, 12.0, 8.0),
                  (Circle((3.0, 4.0), 0.5), Rectangle((8.0, 3.0), (2.0, 0.4), 30.0), Circle((8.3, 3.2), 0.3),
                   Circle((0.7, 6.0), 0.4)))  # the last near the left edge: refined points that edge is nearer to
    field = ClearanceField(scene, 0.05)
    rng = np.random.default_rng(3)
    for trial in range(30):
        n = int(rng.integers(9, 300))  # above the few-point path
        pts = rng.uniform([-1.0, -1.0], [13.0, 9.0], (n, 2))
        pts[: n // 3] = rng.normal([3.0, 4.0], 0.6, (n // 3, 2))  # many within exact reach of an obstacle
        pts[n // 3: n // 2] = rng.normal([0.7, 6.0], 0.5, (n // 2 - n // 3, 2))
        if trial % 3 == 0:
            pts[0] = (8.3, 3.2)  # inside
            pts[1] = (np.nan, 1.0)  # the numpy path takes these
        with np.errstate(invalid="ignore"):  # (the NaN point's cell)
            a = field.clearance(pts)
            b = field.clearance(pts, compiled=False)
        assert a[0].tobytes() == b[0].tobytes() and a[1].tobytes() == b[1].tobytes(), f"trial {trial}"


def test_compiled_steering_is_the_numpy_bytes():
    from testbed.sim.compiled import steering_acceleration
    from testbed.sim.steering import WALL_GUARD_MARGIN, clip_norm, wall_guard

    rng = np.random.default_rng(5)
    for trial in range(30):
        n = int(rng.integers(1, 200))
        goal, vel = rng.normal(0, 1.5, (n, 2)), rng.normal(0, 1.5, (n, 2))
        inverse_tau = np.repeat(1.0 / rng.uniform(0.3, 1.0, n)[:, None], 2, axis=1)
        inter = rng.normal(0, 6.0, (n, 2))  # some beyond the clip
        radii = rng.uniform(0.2, 0.3, n)
        d_wall = rng.uniform(0.1, 0.6, n)
        d_wall[rng.random(n) < 0.3] = np.inf  # far: no guard
        ang = rng.uniform(0, 2 * np.pi, n)
        n_wall = np.stack([np.cos(ang), np.sin(ang)], 1)
        n_wall[np.isinf(d_wall)] = 0.0
        guard = trial % 4 != 0
        want = clip_norm((goal - vel) * inverse_tau + inter, 8.0)
        if guard:
            want = wall_guard(vel, want, radii, d_wall, n_wall, 0.1)
        got = steering_acceleration(goal, vel, inverse_tau, inter, 8.0, radii, d_wall, n_wall, 0.1, guard,
                                    WALL_GUARD_MARGIN)
        assert got.tobytes() == want.tobytes(), f"trial {trial}"


def test_compiled_directions_are_the_numpy_bytes():
    from testbed.experiments.bench_sim import bench_scene
    from testbed.sim import SimConfig, Simulator, sample_directions

    sim = Simulator(bench_scene(50), seed=0, config=SimConfig(record=False))
    grid = sim.routes.grid
    stack = np.stack([sim.routes.field(r).direction for r in sim.scene.regions]).astype(np.float32)
    b = sim.scene.bounds
    rng = np.random.default_rng(11)
    for trial in range(30):
        n = int(rng.integers(9, 400))
        pts = rng.uniform([b.xmin - 2, b.ymin - 2], [b.xmax + 2, b.ymax + 2], (n, 2))  # outside too: clamped
        if trial % 2:
            pts = np.round(pts / grid.resolution) * grid.resolution  # on cell edges
        which = rng.integers(-1, len(stack), n)  # -1 wraps to the last field, as numpy's take does
        a = sample_directions(grid, stack, which, pts)
        c = sample_directions(grid, stack, which, pts, compiled=False)
        assert a.tobytes() == c.tobytes(), f"trial {trial}"
