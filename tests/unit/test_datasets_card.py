"""Each dataset version's README.md: the Hub's YAML front matter, the episodes' numbers, hashed."""

import numpy as np
import pytest
import yaml

from corkit import __version__
from corkit.benchmarks.datasets import synthetic_episodes
from corkit.datasets import load, open_catalog
from corkit.datasets.card import size_category
from corkit.datasets.validate import validate_version
from corkit.errors import CorkitError


def _write(root, name, episodes, env_id="toy-cmdp", obs_dim=3, act_dim=2, source=""):
    with open_catalog(root).writer(name, env_id=env_id, obs_dim=obs_dim, act_dim=act_dim, fps=50,
                                   source=source) as w:
        for ep in episodes:
            w.add_episode(ep)
    return load(name, root)


def _front_matter(text: str) -> dict:
    assert text.startswith("---\n")
    return yaml.safe_load(text.split("---\n", 2)[1])


def test_every_version_has_a_card_the_hub_can_index(tmp_path):
    eps = synthetic_episodes(5, 12, 3, 2, env_id="toy-cmdp")
    v1 = _write(tmp_path, "d", eps[:3], source="collect --expert reward")
    v2 = _write(tmp_path, "d", eps[3:])
    meta = _front_matter((v2.path / "README.md").read_text())
    assert meta == {
        "license": "mit", "task_categories": ["robotics", "reinforcement-learning"],
        "tags": ["LeRobot", "safe-rl", "corkit", "toy-cmdp"], "size_categories": ["n<1K"],
        "pretty_name": "corkit demonstrations on toy-cmdp", "configs": [{"config_name": "default", "data_files": "data/*/*.parquet"}],
    }
    card = (v2.path / "README.md").read_text()
    assert "| env | `toy-cmdp` — corkit toy CMDP (numpy, no physics) |" in card
    assert "| episodes / frames | 5 / 60 at 50 fps |" in card
    assert "| episodes / frames | 3 / 36 at 50 fps |" in (v1.path / "README.md").read_text()
    assert f"| written by | corkit {__version__} (which version of which dataset: `meta/corkit.json`) |" in card
    # the per-expert line is the episodes' own numbers (mean ± sample std over the version)
    ep = v2.episodes
    safe = ep[ep["expert"] == "safe_expert"]
    line = next(ln for ln in card.splitlines() if ln.startswith("| safe_expert | controller `synthetic`"))
    assert line == (f"| safe_expert | controller `synthetic` | 2 | {safe['return'].mean():.2f} ± "
                    f"{safe['return'].std(ddof=1):.2f} | {safe['cost'].mean():.2f} ± {safe['cost'].std(ddof=1):.2f} | "
                    f"{safe['violations'].mean():.1f} | 0/2 |")
    rows = [ln for ln in card.splitlines() if ln.startswith("| 4 | reward_expert |")]
    r = ep.iloc[4]
    assert rows == [f"| 4 | reward_expert | 4 | 12 | {r['return']:.3f} | {r['cost']:.3f} | {r['violations']} | no |"]


def test_the_card_is_hashed_like_every_other_file(tmp_path):
    ds = _write(tmp_path, "d", synthetic_episodes(2, 5, 3, 2, env_id="toy-cmdp"))
    # the card holds the data's numbers, not the name: the same episodes elsewhere hash the same
    same = _write(tmp_path, "other", synthetic_episodes(2, 5, 3, 2, env_id="toy-cmdp"), source="import x.h5")
    assert (same.path / "README.md").read_bytes() == (ds.path / "README.md").read_bytes()
    assert same.content_hash == ds.content_hash
    entry = ds.manifest["files"]["README.md"]
    assert entry["size"] == (ds.path / "README.md").stat().st_size
    assert validate_version(ds.path, ref=ds.ref)["ok"] is True
    card = ds.path / "README.md"
    card.chmod(0o644)
    card.write_text(card.read_text().replace("license: mit", "license: bsd"))  # same size, other bytes
    with pytest.raises(CorkitError, match=r"^d@v1 is invalid: file README.md is corrupt \(sha256 differs"):
        validate_version(ds.path, ref=ds.ref)


def test_a_long_dataset_lists_the_first_episodes_and_a_user_env_is_not_a_tag(tmp_path):
    eps = synthetic_episodes(103, 2, 1, 1, env_id="mypkg.tasks:make_env?horizon=2")
    ds = _write(tmp_path, "long", eps, env_id="mypkg.tasks:make_env?horizon=2", obs_dim=1, act_dim=1)
    card = (ds.path / "README.md").read_text()
    meta = _front_matter(card)
    assert meta["tags"] == ["LeRobot", "safe-rl", "corkit"] and meta["size_categories"] == ["n<1K"]
    assert meta["pretty_name"] == "corkit demonstrations"
    assert "| env | `mypkg.tasks:make_env?horizon=2` |" in card  # described, never imported
    episode_rows = [ln for ln in card.splitlines() if ln.split("|")[1:2] and ln.split("|")[1].strip().isdigit()]
    assert len(episode_rows) == 100 and "… and 3 more episodes: every one is a row of `meta/episodes/`." in card
    assert [size_category(n) for n in (999, 1000, 20_000, 5_000_000)] == ["n<1K", "1K<n<10K", "10K<n<100K",
                                                                          "1M<n<10M"]
    assert np.isfinite(ds.episodes["return"]).all()
