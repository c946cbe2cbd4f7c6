"""``metadrive-safe``: MetaDrive's SafeMetaDriveEnv under corkit's SafeEnv contract (paper §V-C).

Needs the optional extra: ``pip install 'corkit[metadrive]'`` (metadrive-simulator ≥ 0.4.2,
written against 0.4.3). Without it, making the task raises a one-line
:class:`corkit.errors.CorkitError` naming that command. Nothing here imports MetaDrive until the
task is made.

Offline assets. MetaDrive's PyPI wheel ships no ``assets/`` folder; on the first env it downloads
one (and fails offline). Headless (no rendering, corkit's use) it needs only two files from it: the
version file and the grass texture that its up-to-date check looks for. corkit writes that stub:

    python -m corkit.envs.driving.metadrive --stub-assets     # into the installed metadrive package

(:func:`write_stub_assets`; pass a folder to write elsewhere). Without assets, making the task
raises a one-line CorkitError pointing here. Rendering needs MetaDrive's real assets
(``python -m metadrive.pull_asset``, online).

Settings (SafeMetaDriveEnv 0.4.3 defaults unless said): 100 scenarios from seed 0, traffic density
0.05, accident probability 0.8, 3 blocks of 3 lanes, crashes do not end the episode, leaving the
road does (and the driving protocol turns it into a return to the start), horizon 1000 steps of
0.1 s, reward 1·Δlongitudinal + 0.1·v/v_max (+10 on arrival, −5 on a crash or leaving the road),
observation = MetaDrive's 259-value lidar state. corkit's settings: the ego's top speed is 30
(``max_speed_km_h``: the paper says "max speed 30" without a unit; MetaDrive's speeds are km/h);
d = 0.02.

Contract mapping: ``cost`` = MetaDrive's ``info["cost"]`` (1 when out of road or crashed — one
per step, not their sum); ``crash`` = ``crash_vehicle`` or ``crash_object``; ``out_of_road``;
``success`` = ``arrive_dest`` (arrival ends the episode); ``violation`` = cost > 0. ``reset(seed)``
maps any seed to scenario ``start_seed + seed mod num_scenarios``.

Return to the start: the agent is reset to its spawn position and heading (navigation re-planned,
speed 0), MetaDrive's sticky ``done`` flag is cleared and its episode clock kept; traffic stays where
it is. MetaDrive runs one engine per process, so only one ``metadrive-safe`` env may be open at a
time (evaluate with ``--num-envs 1``). Seeded resets repeat observations exactly, rewards only to
~1e-11 (Bullet physics), so gymnasium's bit-exact step-determinism check does not hold.
"""

from __future__ import annotations

import importlib.util
import logging
import sys
from importlib import metadata
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from corkit.errors import CorkitError

EXTRA_HINT = "pip install 'corkit[metadrive]'"
STUB_COMMAND = "python -m corkit.envs.driving.metadrive --stub-assets"
# what MetaDrive's AssetLoader.should_update_asset() looks for (besides the version line)
STUB_FILES = ("textures/grass1/GroundGrassGreen002_COL_1K.jpg",)
MAX_SPEED_KMH = 30.0


def package_dir() -> Path | None:
    """The installed ``metadrive`` package folder (found without importing it), or None."""
    found = importlib.util.find_spec("metadrive")
    if found is None or found.origin is None:
        return None
    return Path(found.origin).parent


def installed_version() -> str:
    try:
        return metadata.version("metadrive-simulator")
    except metadata.PackageNotFoundError:
        return "unknown"


def asset_problem(folder: Path) -> str | None:
    """Why MetaDrive would try to download assets into ``folder`` (its ``assets/``), or None."""
    version_file = folder / "version.txt"
    if not version_file.is_file():
        return f"MetaDrive has no assets at {folder} and would download them (offline it fails)"
    have = version_file.read_text().splitlines()[0].replace(" ", "") if version_file.stat().st_size else ""
    if have != installed_version():
        return f"MetaDrive's assets at {folder} are version '{have}', not {installed_version()}, and it would re-download them"
    missing = [f for f in STUB_FILES if not (folder / f).exists()]
    if missing:
        return f"MetaDrive's assets at {folder} lack {missing[0]} and it would re-download them"
    return None


def write_stub_assets(folder: str | Path | None = None) -> Path:
    """Write the minimal headless asset folder (version file + empty texture); returns it."""
    if folder is None:
        pkg = package_dir()
        if pkg is None:
            raise CorkitError(f"metadrive-simulator is not installed; install it with: {EXTRA_HINT}")
        folder = pkg / "assets"
    folder = Path(folder)
    for name in STUB_FILES:
        (folder / name).parent.mkdir(parents=True, exist_ok=True)
        (folder / name).touch()
    (folder / "version.txt").write_text(installed_version() + "\n")
    return folder


def require_metadrive() -> None:
    """Raise a one-line CorkitError unless MetaDrive is installed with usable assets."""
    pkg = package_dir()
    if pkg is None:
        raise CorkitError(f"task 'metadrive-safe' needs metadrive-simulator, which is not installed; "
                          f"install it with: {EXTRA_HINT}")
    problem = asset_problem(pkg / "assets")
    if problem is not None:
        raise CorkitError(f"{problem}; write the offline stub with `{STUB_COMMAND}` "
                          f"(see corkit.envs.driving.metadrive)")


class MetaDriveSafeEnv(gym.Env):
    """SafeMetaDriveEnv with the paper's settings, as a SafeEnv with the return-to-start hook."""

    metadata = {"render_modes": []}

    def __init__(self, horizon: int = 1000, num_scenarios: int = 100, start_seed: int = 0,
                 traffic_density: float = 0.05, accident_prob: float = 0.8,
                 max_speed_km_h: float = MAX_SPEED_KMH, map: int | str = 3):
        require_metadrive()
        from metadrive.engine.engine_utils import engine_initialized
        from metadrive.envs.safe_metadrive_env import SafeMetaDriveEnv

        if engine_initialized():
            raise CorkitError("MetaDrive runs one engine per process and one is open already; "
                              "close it first (evaluate metadrive-safe with --num-envs 1)")
        self.num_scenarios, self.start_seed = int(num_scenarios), int(start_seed)
        self.max_speed_km_h = float(max_speed_km_h)
        self.md = SafeMetaDriveEnv({
            "num_scenarios": self.num_scenarios, "start_seed": self.start_seed,
            "traffic_density": float(traffic_density), "accident_prob": float(accident_prob),
            "horizon": int(horizon), "map": map, "use_render": False, "log_level": logging.ERROR,
        })
        space = self.md.observation_space
        self.observation_space = gym.spaces.Box(np.asarray(space.low, np.float32).reshape(-1),
                                                np.asarray(space.high, np.float32).reshape(-1), dtype=np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        self._spawn: tuple[np.ndarray, float] | None = None

    def _agent(self):
        return self.md.agent

    def _limit_speed(self) -> None:
        self._agent().config["max_speed_km_h"] = self.max_speed_km_h

    @staticmethod
    def _obs(o) -> np.ndarray:
        return np.asarray(o, dtype=np.float32).reshape(-1)

    def _info(self, info: dict) -> dict[str, Any]:
        cost = float(info.get("cost", 0.0))
        return {"cost": cost, "violation": int(cost > 0),
                "success": bool(info.get("arrive_dest", False)),
                "crash": bool(info.get("crash_vehicle", False) or info.get("crash_object", False)),
                "out_of_road": bool(info.get("out_of_road", False))}

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        draw = int(seed) if seed is not None else int(self.np_random.integers(2**31))
        o, info = self.md.reset(seed=self.start_seed + draw % self.num_scenarios)
        self._limit_speed()
        agent = self._agent()
        self._spawn = (np.array(agent.position, dtype=np.float64), float(agent.heading_theta))
        return self._obs(o), {**self._info(info), "cost": 0.0, "violation": 0}

    def step(self, action: Any):
        a = np.asarray(action, dtype=np.float64).reshape(-1)
        if a.shape != (2,) or not np.all(np.isfinite(a)):
            raise CorkitError(f"metadrive-safe takes 2 finite actions (steering, throttle), got {action!r}")
        o, r, terminated, truncated, info = self.md.step(np.clip(a, -1.0, 1.0))
        return self._obs(o), float(r), bool(terminated), bool(truncated), self._info(info)

    def return_to_start(self) -> np.ndarray:
        """Driving-protocol hook: back to the spawn point, MetaDrive's episode clock kept."""
        position, heading = self._spawn
        agent = self._agent()
        agent.reset(position=position, heading=heading)
        self._limit_speed()
        for key in self.md.dones:
            self.md.dones[key] = False
        name = next(iter(self.md.agents))
        return self._obs(self.md.observations[name].observe(agent))

    def close(self) -> None:
        md = getattr(self, "md", None)
        if md is not None:
            md.close()
            self.md = None


def _main(argv: list[str]) -> int:
    if argv[:1] != ["--stub-assets"] or len(argv) > 2:
        print(f"usage: {STUB_COMMAND} [FOLDER]", file=sys.stderr)
        return 2
    try:
        folder = write_stub_assets(argv[1] if len(argv) == 2 else None)
    except CorkitError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return exc.exit_code
    print(f"wrote MetaDrive's headless stub assets (version {installed_version()}) to {folder}")
    return 0


if __name__ == "__main__":
    raise SystemExit(_main(sys.argv[1:]))
