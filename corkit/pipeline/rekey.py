"""Re-keying published results when a pipeline pins a value its runs already trained with.

When an algorithm's default changes, every shipped pipeline whose published runs trained at the
old default pins the old value (``set = [..., "log_std_init=-1.0"]``), so that a rerun of the
file trains its missing cells as the published ones were trained. The pin changes the pinned
stage's portable key (it hashes the options as written, :mod:`corkit.pipeline.published`) and
the keys of every stage after it, although nothing any of them ran with changed, so without
more the whole sweep would count as stale and retrain.

:func:`rekey` moves each published record from its key under the file *before* the pin to its
key under the file *after* it, and only when the two files describe the same runs:

- a ``train`` stage may differ only by items added to its ``set``, and each added ``KEY=VALUE``
  must equal what the run recorded in its published ``config.toml`` (``[algo] KEY``, or for a
  setting the run predates the value it ran with, ``LEGACY_DEFAULTS``);
- every other stage must have the same command, options and arguments (its upstream keys may
  change).

Anything else is refused with one line naming the stage, and nothing is written. A record that
is already stale under the file before (a cell that would retrain anyway) is left as it is.
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

from corkit.errors import CorkitError
from corkit.pipeline.published import Published, portable, portable_keys
from corkit.pipeline.stage import Pipeline, as_list


def rekey(before: Pipeline, after: Pipeline, *, write: bool = True) -> list[tuple[str, str, str]]:
    """Re-key ``after``'s published records (see the module docstring); returns (stage, old key,
    new key) for each record moved. ``write=False`` checks and reports without writing."""
    if after.results is None or before.results is None or Path(before.results) != Path(after.results):
        raise CorkitError("rekey needs both pipeline files to publish into the same results folder "
                          f"(before: {before.results}, after: {after.results})")
    published = Published(after)
    old_keys, new_keys = portable_keys(before), published.keys
    moved: dict[str, dict[str, Any]] = {}
    report: list[tuple[str, str, str]] = []
    for name in after.order:
        entry = published.stages.get(name)
        if not entry or name not in before.stages or entry.get("key") != old_keys.get(name):
            continue  # never published, or already stale: it retrains under either file
        if new_keys[name] == entry["key"]:
            continue
        _same_run(name, before, after, entry, published.dir)
        moved[name] = {**entry, "key": new_keys[name]}
        report.append((name, entry["key"], new_keys[name]))
    if write and moved:
        published.update(moved)
    return report


def _same_run(name: str, before: Pipeline, after: Pipeline, entry: dict[str, Any], results: Path) -> None:
    old, new = before.stages[name], after.stages[name]
    old_opts, new_opts = portable(old.options, str(before.root)), portable(new.options, str(after.root))
    if old.command != new.command or portable(old.args, str(before.root)) != portable(new.args, str(after.root)):
        raise CorkitError(f"stage '{name}': its command or arguments changed; rekey only moves records "
                          "across pinned values (rerun the stage instead)")
    pinned = as_list(new_opts.get("set", [])) if new.command == "train" else []
    rest_old = {k: v for k, v in old_opts.items() if not (pinned and k == "set")}
    rest_new = {k: v for k, v in new_opts.items() if not (pinned and k == "set")}
    if rest_old != rest_new:
        changed = sorted(k for k in rest_old.keys() | rest_new.keys() if rest_old.get(k) != rest_new.get(k))
        raise CorkitError(f"stage '{name}': option(s) {', '.join(changed)} changed; rekey only moves records "
                          "across pinned values (rerun the stage instead)")
    added = list(pinned)
    for item in as_list(old_opts.get("set", [])):
        if item not in added:
            raise CorkitError(f"stage '{name}': set item '{item}' was removed or changed; rekey only moves "
                              "records across added pins (rerun the stage instead)")
        added.remove(item)
    if added:
        _check_pins(name, added, entry, results)


def _check_pins(name: str, items: list[str], entry: dict[str, Any], results: Path) -> None:
    """Each ``KEY=VALUE`` in ``items`` equals what the stage's published run trained with."""
    from corkit.training.config import legacy_defaults, parse_overrides  # torch: only when pins are checked

    configs = [rel for rel in entry.get("files", {}) if Path(rel).name == "config.toml"]
    if not configs:
        raise CorkitError(f"stage '{name}': its published record has no config.toml to check the pins against")
    path = results / configs[0]
    try:
        recorded = tomllib.loads(path.read_text())
        algo, table = recorded["run"]["algo"], recorded["algo"]
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError, KeyError, TypeError) as exc:
        raise CorkitError(f"stage '{name}': cannot read its run's settings from '{path}' "
                          f"({type(exc).__name__})") from None
    ran_with = {**legacy_defaults(algo), **table}
    for key, value in parse_overrides(items).items():
        if key not in ran_with:
            raise CorkitError(f"stage '{name}': pin '{key}' is not a setting its run ({path}) recorded")
        if not _equal(ran_with[key], value):
            raise CorkitError(f"stage '{name}': pin {key}={value!r} but its run trained with "
                              f"{key}={ran_with[key]!r} ({path})")


def _equal(a: Any, b: Any) -> bool:
    """TOML-read values compared as settings: -1 and -1.0 are one value, [64, 64] one list."""
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_equal(x, y) for x, y in zip(a, b))
    numbers = (int, float)
    if isinstance(a, numbers) and isinstance(b, numbers) and not isinstance(a, bool) and not isinstance(b, bool):
        return float(a) == float(b)
    return type(a) is type(b) and a == b
