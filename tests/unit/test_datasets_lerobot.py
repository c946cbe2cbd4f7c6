"""Loading corkit versions with lerobot's LeRobotDataset, HF `datasets` and `huggingface_hub`.

None is a corkit dependency (lerobot 0.4.4 caps torch < 2.11 and pulls CUDA), so these tests are
skipped where they are not importable — the README's test command skips them. `.ci/run` runs
them through `.ci/lerobot`, in a second venv built once per machine (lerobot 0.4.4 without its
dependencies on torch 2.14.1 + torchvision 0.29.1, `.ci/lerobot-requirements.txt`), with
CORKIT_REQUIRE_LEROBOT=1: there a missing module fails the test instead of skipping it.
"""

import importlib
import os

import numpy as np
import pytest

from corkit.benchmarks.datasets import synthetic_episodes
from corkit.datasets import load, open_catalog


def need(module: str):
    """The module, or a skip where it is absent (a failure in .ci/lerobot's venv)."""
    if os.environ.get("CORKIT_REQUIRE_LEROBOT"):
        return importlib.import_module(module)
    return pytest.importorskip(module)


def two_versions(root, obs_dim, act_dim):
    eps = synthetic_episodes(5, 12, obs_dim, act_dim, env_id="bench")
    for part in (eps[:3], eps[3:]):
        with open_catalog(root).writer("d", env_id="bench", obs_dim=obs_dim, act_dim=act_dim, fps=50) as w:
            for ep in part:
                w.add_episode(ep)
    return load("d", root)


@pytest.mark.parametrize("act_dim", [1, 2])
def test_lerobot_dataset_loads_a_version(tmp_path, act_dim):
    lerobot = need("lerobot.datasets.lerobot_dataset")
    torch = need("torch")
    ds = two_versions(tmp_path, 3, act_dim)
    lr = lerobot.LeRobotDataset("corkit/d", root=ds.path)
    assert (lr.num_episodes, lr.num_frames, lr.fps) == (5, 60, 50)
    states = torch.stack([lr[i]["observation.state"] for i in range(len(lr))]).numpy()
    np.testing.assert_array_equal(states, ds.states())
    actions = torch.stack([lr[i]["action"] for i in range(len(lr))]).numpy().reshape(60, -1)
    np.testing.assert_array_equal(actions, ds.actions())
    assert [lr[i]["task"] for i in (0, 12, 24)] == ["reward_expert", "safe_expert", "reward_expert"]
    windowed = lerobot.LeRobotDataset("corkit/d", root=ds.path,
                                      delta_timestamps={"observation.state": [-0.02, 0.0]})
    assert windowed[12]["observation.state_is_pad"].tolist() == [True, False]  # episode start
    assert lerobot.LeRobotDataset("corkit/d", root=ds.path, episodes=[4]).num_frames == 12


def test_hf_datasets_loads_the_folder(tmp_path):
    hf = need("datasets")
    if not hasattr(hf, "load_dataset"):  # ./datasets (the corkit data folder) as a namespace package
        assert not os.environ.get("CORKIT_REQUIRE_LEROBOT"), "`datasets` is corkit's data folder, not HF's"
        pytest.skip("Hugging Face datasets is not installed")
    ds = two_versions(tmp_path, 3, 2)
    loaded = hf.load_dataset(str(ds.path), split="train", cache_dir=str(tmp_path / "cache"))
    assert loaded.num_rows == 60
    np.testing.assert_array_equal(np.asarray(loaded.with_format("numpy")["observation.state"]),
                                  ds.states())


def test_the_version_card_reads_as_a_hub_dataset_card(tmp_path):
    hub = need("huggingface_hub")
    ds = two_versions(tmp_path, 3, 2)
    card = hub.DatasetCard.load(ds.path / "README.md")  # a local file: no network
    assert card.data.license == "mit" and card.data.pretty_name == "corkit demonstrations"
    assert card.data.tags == ["LeRobot", "safe-rl", "corkit"]  # 'bench' is no registered task
    assert card.data.task_categories == ["robotics", "reinforcement-learning"]
    assert card.data.configs == [{"config_name": "default", "data_files": "data/*/*.parquet"}]
    assert "| episodes / frames | 5 / 60 at 50 fps |" in card.text
