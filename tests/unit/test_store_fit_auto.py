"""``corkit fit --kernel auto``: every kernel's held-out separation measured, the best kept and
said why; the default stays the paper's formula."""

import builtins
import json

import pytest
from cli_helpers import json_output, one_error_line

from corkit.store.fit import AUTO_AUC_TIE, choose_kernel
from corkit.store.separation import Separation
from tests.unit.store_helpers import build


def _fit(cli, store, *args):
    return json_output(cli("fit", "--store", store, "--json", *args))


def test_auto_keeps_the_kernel_that_separates_best_and_says_why(cli, tmp_path):
    build(tmp_path, name="st", dim=2)
    store = tmp_path / "st"
    compared = {s["kernel"]: s for s in _fit(cli, store, "--kernel", "paper", "--compare")["separation"]}
    # on these states the paper's formula ranks well but hardly spreads: it does not separate
    assert not compared["paper"]["separated"] and compared["classifier"]["separated"]
    auto = _fit(cli, store, "--kernel", "auto")
    assert auto["kernel"]["name"] == "classifier" and auto["auto"]["chosen"] == "classifier"
    assert auto["auto"]["measured"] == ["paper", "knn", "classifier"]
    # the same held-out numbers as --compare (same split, same seed), the kept kernel first
    got = {s["kernel"]: (s["auc"], s["spread"]) for s in auto["separation"]}
    assert got == {k: (s["auc"], s["spread"]) for k, s in compared.items()}
    assert auto["separation"][0]["kernel"] == "classifier" and auto["separated"] and auto["warning"] is None
    c, p = compared["classifier"], compared["paper"]
    assert auto["auto"]["reason"].startswith(
        f"kept classifier: of the 2 kernels that separate the experts it ranks about as well as the best "
        f"(held-out AUC within {AUTO_AUC_TIE}) and spreads CoR the widest (AUC {c['auc']:.3f}, spread "
        f"{c['spread']:.3g}); paper: AUC {p['auc']:.3f}, spread {p['spread']:.3g}, too little spread; knn:")
    assert auto["auto"]["reason"].endswith("; the paper's formula is --kernel paper")
    stats = json.loads((store / "stats.json").read_text())
    assert stats["kernel"]["name"] == "classifier" and stats["diagnostics"]["auto"] == auto["auto"]
    # the console says it too, and the default is still the paper's formula
    res = cli("fit", "--store", store, "--kernel", "auto")
    assert res.exit_code == 0 and f"kernel auto: {auto['auto']['reason']}" in " ".join(res.output.split())
    assert _fit(cli, store)["kernel"]["name"] == "paper"


def _sep(kernel, auc, spread, separated):
    return Separation(kernel, {}, auc, {}, spread, {}, separated)


def test_the_choice_rule():
    # a kernel that separates beats one that ranks better but does not
    pick = choose_kernel([_sep("paper", 0.95, 0.05, False), _sep("knn", 0.80, 0.30, True)])
    assert pick["chosen"] == "knn" and pick["reason"].startswith("kept knn, the one kernel of 2 that separates")
    # among those that separate: AUC within the tie, then the wider spread
    pick = choose_kernel([_sep("knn", 0.91, 0.27, True), _sep("classifier", 0.90, 0.83, True)])
    assert pick["chosen"] == "classifier"
    pick = choose_kernel([_sep("knn", 0.95, 0.27, True), _sep("classifier", 0.90, 0.83, True)])
    assert pick["chosen"] == "knn"  # 0.05 apart: the better ranking wins
    pick = choose_kernel([_sep("paper", 0.70, 0.04, False), _sep("classifier", 0.71, 0.20, False)])
    assert pick["chosen"] == "classifier" and "though none separates the experts" in pick["reason"]
    assert "too little AUC and spread" in pick["reason"]


def test_auto_without_faiss_measures_the_others_and_says_so(cli, tmp_path, monkeypatch):
    build(tmp_path, name="st", dim=2)
    real_import = builtins.__import__

    def no_faiss(name, *args, **kwargs):
        if name == "faiss":
            raise ImportError("No module named 'faiss'")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_faiss)
    auto = _fit(cli, tmp_path / "st", "--kernel", "auto")
    assert auto["auto"]["measured"] == ["paper", "classifier"]
    assert "knn not measured (needs faiss-cpu: pip install faiss-cpu)" in auto["auto"]["reason"]


def test_an_unknown_kernel_names_auto_too(cli, tmp_path):
    build(tmp_path, name="st", dim=2)
    assert one_error_line(cli("fit", "--store", tmp_path / "st", "--kernel", "nope")) == (
        "error: unknown --kernel 'nope'; known kernels: paper, knn, classifier, or auto (each measured, "
        "the best held-out separation kept)")


@pytest.mark.parametrize("kernel", ["paper", "classifier"])
def test_an_explicit_kernel_is_fitted_as_before(cli, tmp_path, kernel):
    build(tmp_path, name="st", dim=2)
    d = _fit(cli, tmp_path / "st", "--kernel", kernel)
    assert d["kernel"]["name"] == kernel and "auto" not in d
    assert [s["kernel"] for s in d["separation"]] == [kernel]
