"""The optional driving extras: one-line errors when absent, MetaDrive's offline stub assets, the adapter."""

import sys

import numpy as np
import pytest

from corkit import envs
from corkit.envs import driving
from corkit.envs.driving import metadrive as md
from corkit.errors import CorkitError

HAVE_METADRIVE = md.package_dir() is not None
ASSETS = md.asset_problem(md.package_dir() / "assets") if HAVE_METADRIVE else "not installed"
needs_metadrive = pytest.mark.skipif(
    not HAVE_METADRIVE or ASSETS is not None,
    reason="metadrive-simulator not installed (optional extra: pip install 'corkit[metadrive]')"
    if not HAVE_METADRIVE else f"MetaDrive has no usable assets ({ASSETS}); run {md.STUB_COMMAND}")


def _one_line(exc: pytest.ExceptionInfo) -> str:
    msg = str(exc.value)
    assert "\n" not in msg
    return msg


def test_metadrive_absent_names_the_extra(monkeypatch):
    monkeypatch.setattr(md, "package_dir", lambda: None)
    with pytest.raises(CorkitError) as exc:
        envs.make("metadrive-safe")
    assert "pip install 'corkit[metadrive]'" in _one_line(exc)
    with pytest.raises(CorkitError, match="not installed"):
        md.write_stub_assets()


def test_metadrive_without_assets_says_so_and_how_to_stub_them(monkeypatch, tmp_path):
    monkeypatch.setattr(md, "package_dir", lambda: tmp_path)
    monkeypatch.setattr(md, "installed_version", lambda: "0.4.3")
    with pytest.raises(CorkitError) as exc:
        envs.make("metadrive-safe")
    msg = _one_line(exc)
    assert "no assets" in msg and md.STUB_COMMAND in msg
    folder = md.write_stub_assets()
    assert folder == tmp_path / "assets" and md.asset_problem(folder) is None
    assert (folder / "version.txt").read_text().strip() == "0.4.3"
    monkeypatch.setattr(md, "installed_version", lambda: "0.4.4")
    assert "version '0.4.3', not 0.4.4" in md.asset_problem(folder)
    md.write_stub_assets(tmp_path / "elsewhere")
    assert md.asset_problem(tmp_path / "elsewhere") is None


def test_stub_assets_command_line(monkeypatch, tmp_path, capsys):
    monkeypatch.setattr(md, "installed_version", lambda: "0.4.3")
    assert md._main(["--stub-assets", str(tmp_path / "a")]) == 0
    assert "wrote MetaDrive's headless stub assets" in capsys.readouterr().out
    assert md._main(["--bogus"]) == 2


def test_highway_env_absent_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "highway_env", None)  # import highway_env → ModuleNotFoundError
    monkeypatch.delitem(sys.modules, "corkit.envs.driving.highway", raising=False)
    monkeypatch.delattr(driving, "highway", raising=False)  # `from package import name` looks here first
    with pytest.raises(CorkitError) as exc:
        envs.make("highway-safe")
    assert "pip install 'corkit[driving]'" in _one_line(exc)


def test_metadrive_spec():
    s = envs.spec("metadrive-safe")
    assert (s.obs_dim, s.act_dim, s.cost_threshold, s.max_episode_steps) == (259, 2, 0.02, 1000)


@needs_metadrive
def test_metadrive_contract_seeding_and_return_to_start():
    from gymnasium.utils import env_checker as ec

    env = envs.make("metadrive-safe")
    try:
        # not check_env: its step-determinism check compares rewards bit for bit, and MetaDrive's
        # (Bullet physics) repeat only to ~1e-11 after a reset with the same seed
        for check in (ec.check_reset_return_type, ec.check_reset_seed_determinism, ec.check_reset_options):
            check(env.unwrapped)
        env.reset(seed=4)
        first = [env.step(np.array([0.3, 0.5], np.float32))[1] for _ in range(3)]
        env.reset(seed=4)
        np.testing.assert_allclose([env.step(np.array([0.3, 0.5], np.float32))[1] for _ in range(3)],
                                   first, rtol=1e-6)
        obs, info = env.reset(seed=3)
        again, _ = env.reset(seed=3)
        np.testing.assert_array_equal(obs, again)
        assert obs.shape == (259,) and obs.dtype == np.float32 and info["cost"] == 0.0
        assert env.unwrapped.md.agent.max_speed_km_h == pytest.approx(30.0)
        for k in range(1, 400):  # full throttle, steering right: leaves the road
            obs, r, term, trunc, info = env.step(np.array([0.6, 1.0], np.float32))
            if info["out_of_road"]:
                break
        assert info["out_of_road"] and info["returned_to_start"] and info["cost"] >= 1.0
        assert not term and info["episode_step"] == k
        spawn = env.unwrapped._spawn[0]
        assert np.allclose(env.unwrapped.md.agent.position, spawn, atol=0.5)
        _, _, term, _, info = env.step(np.zeros(2, np.float32))
        assert not term and info["episode_step"] == k + 1
        with pytest.raises(CorkitError, match="one engine per process"):
            envs.make("metadrive-safe")
    finally:
        env.close()
