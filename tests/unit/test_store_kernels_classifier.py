"""The classifier kernel: outputs in (0, 1), calibrated against the Bayes posterior of two known
Gaussians, Platt scaling against a grid search, seeded and tensor-only weights, bad input."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

import corkit.store
from corkit.errors import CorkitError
from corkit.hashing import sha256_file
from corkit.store import FitConfig, array_source, fit_store, write_store
from corkit.store.classifier import calibration_error, platt_fit

SHIFT = 0.75   # A ~ N(+SHIFT·e0, I), B ~ N(−SHIFT·e0, I): Bayes log-odds = 2·SHIFT·x0


@pytest.fixture(autouse=True)
def _one_thread(torch_one_thread):
    yield


@pytest.fixture
def fast(monkeypatch):
    """Tests that do not judge the fit: fewer optimiser steps on their small stores."""
    monkeypatch.setattr("corkit.store.classifier.MIN_STEPS", 40)


def _gaussians(tmp_path, name="g", n_eps=10, length=200, dim=2, shift=SHIFT, seed=0):
    rng = np.random.default_rng(seed)
    e0 = np.eye(dim)[0]

    def eps(sign):
        return [(rng.normal(size=(length, dim)) + sign * shift * e0, np.zeros((length, 1)))
                for _ in range(n_eps)]

    return write_store(tmp_path / name, [array_source("a@v1", eps(1))], [array_source("b@v1", eps(-1))])


def _fresh(n, dim=2, seed=1):
    """n fresh states of each expert, labels (1 = reward expert) and the Bayes posterior."""
    rng = np.random.default_rng(seed)
    e0 = np.eye(dim)[0]
    x = np.r_[rng.normal(size=(n, dim)) + SHIFT * e0, rng.normal(size=(n, dim)) - SHIFT * e0]
    y = np.r_[np.ones(n, bool), np.zeros(n, bool)]
    return x.astype(np.float32), y, 1 / (1 + np.exp(-2 * SHIFT * x[:, 0]))


@pytest.mark.parametrize("hidden", [(), (16, 16)])
def test_classifier_is_calibrated_on_two_known_gaussians(tmp_path, hidden):
    path = _gaussians(tmp_path)
    rep = fit_store(FitConfig(store=path, kernel="classifier", hidden=hidden, epochs=20))
    info = rep.kernel["info"]
    assert info["calibration_error"] < 0.05
    st = corkit.store.open(path, kernel="classifier")
    x, y, bayes = _fresh(5000)
    p = st.cor(x).astype(np.float64)
    assert p.dtype == np.float64 and ((p > 0) & (p < 1)).all()
    # reliability: in every well-filled bin, the mean prediction matches the frequency of reward
    bins = np.minimum((p * 10).astype(int), 9)
    for b in range(10):
        m = bins == b
        if m.sum() >= 200:
            assert abs(p[m].mean() - y[m].mean()) < 0.06, (b, p[m].mean(), y[m].mean())
    assert calibration_error(p, y) < 0.04
    assert np.abs(p - bayes).mean() < 0.04   # close to the true posterior
    sep = rep.separation[0]
    assert sep.kernel == "classifier" and 0.8 < sep.auc < 0.9   # Bayes AUC = Φ(2·0.75/√2) ≈ 0.856


def test_output_stays_inside_the_unit_interval(tmp_path, fast):
    path = _gaussians(tmp_path, shift=5.0, n_eps=4, length=100)   # perfectly separable
    rep = fit_store(FitConfig(store=path, kernel="classifier", hidden=(8,)))
    assert rep.separation[0].auc == 1.0
    st = corkit.store.open(path)
    far = np.array([[1e6, 0], [-1e6, 0], [0, 1e6], [3e38, -3e38]], np.float32)
    p = st.cor(far)
    assert ((p > 0) & (p < 1)).all() and p[0] > 0.5 > p[1]


def test_platt_scaling_against_a_grid_search():
    rng = np.random.default_rng(0)
    f = rng.normal(0, 2, 4000)
    y = rng.random(4000) < 1 / (1 + np.exp(-(0.7 * f - 0.3)))
    a, b = platt_fit(f, y)
    n_pos, n_neg = y.sum(), (~y).sum()
    t = np.where(y, (n_pos + 1) / (n_pos + 2), 1 / (n_neg + 2))
    w = np.where(y, 0.5 / n_pos, 0.5 / n_neg)
    loss = lambda a, b: (w * (np.logaddexp(0, a * f + b) - t * (a * f + b))).sum()  # noqa: E731
    grid = [(loss(ga, gb), ga, gb) for ga in np.linspace(0.3, 1.2, 46) for gb in np.linspace(-1, 1, 101)]
    best = min(grid)
    assert loss(a, b) <= best[0] + 1e-12
    assert abs(a - best[1]) <= 0.03 and abs(b - best[2]) <= 0.03
    assert a == pytest.approx(0.7, abs=0.1)
    # perfectly separated logits: the smoothed targets keep a finite
    a, b = platt_fit(np.r_[np.full(50, 3.0), np.full(50, -3.0)], np.r_[np.ones(50, bool), np.zeros(50, bool)])
    assert np.isfinite(a) and 0 < a < 10
    with pytest.raises(CorkitError, match="both expert sets"):
        platt_fit([1.0, 2.0], [True, True])


def test_weights_are_tensors_seeded_recorded_and_reported(tmp_path, fast):
    path = _gaussians(tmp_path, n_eps=4, length=100)
    rep = fit_store(FitConfig(store=path, kernel="classifier", hidden=(8, 4)))
    rec = json.loads((path / "stats.json").read_text())["kernel"]
    assert rec["name"] == "classifier" and rec["params"] == {"hidden": [8, 4], "epochs": 20, "seed": 0}
    f = path / rec["files"]["weights"]["name"]
    assert f.name.startswith("classifier-") and rec["files"]["weights"]["sha256"] == sha256_file(f)
    w = torch.load(f, weights_only=True)
    assert set(w) == {"w0", "b0", "w1", "b1", "w2", "b2", "platt"}
    assert all(isinstance(v, torch.Tensor) for v in w.values())
    assert rep.kernel["info"]["n_parameters"] == (2 * 8 + 8) + (8 * 4 + 4) + (4 + 1)
    assert rep.kernel["info"]["bytes"] == f.stat().st_size and rep.kernel["info"]["fit_seconds"] > 0
    again = fit_store(FitConfig(store=path, kernel="classifier", hidden=(8, 4)))
    assert again.kernel["files"] == rep.kernel["files"]            # seeded: the same bytes
    other = fit_store(FitConfig(store=path, kernel="classifier", hidden=(8, 4), seed=1))
    assert other.kernel["files"] != rep.kernel["files"]
    assert [p.name for p in path.glob("classifier-*.pt")] == [other.kernel["files"]["weights"]["name"]]


def test_torch_input_and_bad_states(tmp_path, fast):
    path = _gaussians(tmp_path, n_eps=4, length=100)
    fit_store(FitConfig(store=path, kernel="classifier", hidden=(8,), normalize="standard"))
    st = corkit.store.open(path)
    x, _, _ = _fresh(300)
    got = st.cor(torch.from_numpy(x))
    assert isinstance(got, torch.Tensor) and got.dtype == torch.float32 and got.shape == (600,)
    np.testing.assert_allclose(got.numpy(), st.cor(x), rtol=1e-6)
    np.testing.assert_allclose(st.cor(x.astype(np.float64)), st.cor(x), rtol=1e-6)
    x[7, 1] = np.nan
    with pytest.raises(CorkitError, match=r"NaN/inf \(row 7\)"):
        st.cor(x)
    with pytest.raises(CorkitError, match=r"NaN/inf \(row 7\)"):
        st.cor(torch.from_numpy(x))
    with pytest.raises(CorkitError, match=r"shape \(N, 2\), got \(3, 5\)"):
        st.cor(np.zeros((3, 5), np.float32))


def test_corrupt_or_mismatched_weights_are_one_line(tmp_path, fast):
    path = _gaussians(tmp_path, n_eps=4, length=100)
    fit_store(FitConfig(store=path, kernel="classifier", hidden=(8,)))
    d = json.loads((path / "stats.json").read_text())
    f = path / d["kernel"]["files"]["weights"]["name"]
    data = bytearray(f.read_bytes())
    data[len(data) // 2] ^= 0xFF
    f.write_bytes(bytes(data))
    with pytest.raises(CorkitError, match="classifier weights .* do not match their record"):
        corkit.store.open(path).cor(np.zeros((1, 2), np.float32))
    # a well-formed file of the wrong architecture
    torch.save({"w0": torch.zeros(3, 2), "b0": torch.zeros(3), "w1": torch.zeros(1, 3),
                "b1": torch.zeros(1), "platt": torch.zeros(2)}, f)
    d["kernel"]["files"]["weights"].update(bytes=f.stat().st_size, sha256=sha256_file(f))
    (path / "stats.json").write_text(json.dumps(d))
    with pytest.raises(CorkitError, match=r"do not have the shapes of a \[2, 8, 1\] network"):
        corkit.store.open(path).cor(np.zeros((1, 2), np.float32))
    with pytest.raises(CorkitError, match="fitted for the 'classifier' CoR kernel, not 'knn'"):
        corkit.store.open(path, kernel="knn")
    for kw, msg in [(dict(hidden=(0,)), "--hidden must be"), (dict(epochs=0), "--epochs must be")]:
        with pytest.raises(CorkitError, match=msg):
            fit_store(FitConfig(store=path, kernel="classifier", **kw))
