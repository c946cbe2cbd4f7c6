"""A run records the fitted kernel and its statistics; a refit store is refused on resume."""

import numpy as np
import pytest

from corkit.errors import CorkitError
from corkit.store import FitConfig, array_source, fit_store, write_store
from corkit.training import CorConfig, resume, train
from tests.unit.test_trainer import tiny


def _store(tmp_path):
    rng = np.random.default_rng(0)

    def source(name, shift):
        eps = [(rng.normal(shift, 0.3, size=(50, 2)), rng.uniform(-1, 1, size=(50, 1))) for _ in range(4)]
        return array_source(f"{name}@v1", eps, env_id="toy-cmdp", kind=f"{name}_expert")

    path = tmp_path / "store"
    write_store(path, [source("reward", 0.5)], [source("safe", -0.5)])
    fit_store(FitConfig(store=path))
    return path


def test_refit_store_is_refused_on_resume(tmp_path):
    store = _store(tmp_path)
    run = train(tiny(tmp_path, algo="trc", steps=200, cor=CorConfig(enabled=True, store=str(store))))
    text = (run / "config.toml").read_text()
    assert 'kernel = "paper"' in text and "stats_hash = " in text
    resume(run, steps=300)  # same fit: fine
    fit_store(FitConfig(store=store, alpha=1.0))  # a different fit changes CoR
    with pytest.raises(CorkitError, match="was refitted since the run started"):
        resume(run, steps=400)
