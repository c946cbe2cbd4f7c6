"""Re-keying published results when a pipeline pins a value its runs already trained with.

When an algorithm's default changes, every shipped pipeline whose published runs trained at the
old default pins the old value (``set = [..., "log_std_init=-1.0"]``), so that a rerun of the
file trains its missing cells as the published ones were trained. The pin changes the pinned
stage's portable key (it hashes the options as written, :mod:`corkit.pipeline.published`) and
the keys of every stage after it, although nothing any of them ran with changed, so without
more the whole sweep would count as stale and retrain.

:func:`rekey` moves each published record from its key under the file *before* the pin to its
key under the file *after* it, and only when the two files describe the same runs. Every stage
of the file after is compared with the file before:

- *the same*: the same command, options, arguments and upstream stages;
- *pinned*: a published ``train`` stage that differs only by ``set`` items it gained or changed
  (read as ``--set`` reads them), each equal to what the run recorded in its published
  ``config.toml`` (``[algo] KEY``, or for a setting the run predates the value it ran with,
  ``LEGACY_DEFAULTS``);
- *changed*: anything else, including a stage the file before did not have.

A record moves only when its stage and every stage upstream of it are the same or pinned;
one that is not, or whose stage is itself changed, is refused with one line naming the stage,
and then nothing is written. A record that is already stale under the file before (a cell that
would retrain anyway), or whose files no longer match their hashes, is left as it is.
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

from corkit.errors import CorkitError
from corkit.pipeline.published import Published, portable, portable_keys
from corkit.pipeline.stage import Pipeline, Stage, as_list
from corkit.training.config import legacy_defaults, parse_overrides


def rekey(before: Pipeline, after: Pipeline, *, write: bool = True) -> list[tuple[str, str, str]]:
    """Re-key ``after``'s published records (see the module docstring); returns (stage, old key,
    new key) for each record moved. ``write=False`` checks and reports without writing."""
    if after.results is None or before.results is None or Path(before.results) != Path(after.results):
        raise CorkitError("rekey needs both pipeline files to publish into the same results folder "
                          f"(before: {before.results}, after: {after.results})")
    published = Published(after)
    old_keys, new_keys = portable_keys(before), published.keys
    current = {name: entry for name, entry in published.stages.items()
               if name in after.stages and entry.get("key") == old_keys.get(name) and published.intact(entry)}
    changed = {name: why for name in after.order
               if (why := _difference(name, before, after, current.get(name), published.dir))}
    moved: dict[str, dict[str, Any]] = {}
    report: list[tuple[str, str, str]] = []
    for name in after.order:
        entry = current.get(name)
        if entry is None or new_keys[name] == entry["key"]:
            continue
        for up in after.upstream([name]):
            if up in changed:
                where = "its definition" if up == name else f"upstream stage '{up}'"
                raise CorkitError(f"stage '{name}': {where} changed ({changed[up]}); rekey only moves records "
                                  "across pinned values (rerun the stage instead)")
        moved[name] = {**entry, "key": new_keys[name]}
        report.append((name, entry["key"], new_keys[name]))
    if write and moved:
        published.update(moved)
    return report


def _difference(name: str, before: Pipeline, after: Pipeline, entry: dict[str, Any] | None,
                results: Path) -> str | None:
    """None when stage ``name`` is the same in both files or only pinned (checked against its
    published run); otherwise what changed, in a few words. Raises on a pin that does not
    match its run."""
    if name not in before.stages:
        return "not in the file before"
    old, new = before.stages[name], after.stages[name]
    if old.command != new.command:
        return "its command"
    if portable(old.args, str(before.root)) != portable(new.args, str(after.root)):
        return "its arguments"
    if sorted(old.needs) != sorted(new.needs):
        return "the stages it needs"
    old_opts, new_opts = portable(old.options, str(before.root)), portable(new.options, str(after.root))
    options = sorted(k for k in old_opts.keys() | new_opts.keys()
                     if old_opts.get(k) != new_opts.get(k) and not (k == "set" and new.command == "train"))
    if options:
        return f"option(s) {', '.join(options)}"
    if old_opts.get("set") == new_opts.get("set"):
        return None
    old_set, new_set = _settings(old), _settings(new)
    if removed := sorted(k for k in old_set if k not in new_set):
        return f"set item(s) {', '.join(removed)} removed"
    pins = {k: v for k, v in new_set.items() if k not in old_set or not same_setting(old_set[k], v)}
    if not pins:
        return None  # the same settings, written differently
    if entry is None:
        return "set items added to a stage with no current published run to check them against"
    _check_pins(name, pins, entry, results)
    return None


def _settings(stage: Stage) -> dict[str, Any]:
    return parse_overrides([str(item) for item in as_list(stage.options.get("set", []))])


def _check_pins(name: str, pins: dict[str, Any], entry: dict[str, Any], results: Path) -> None:
    """Each pinned setting equals what the stage's published run trained with."""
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
    for key, value in pins.items():
        if key not in ran_with:
            raise CorkitError(f"stage '{name}': pin '{key}' is not a setting its run ({path}) recorded")
        if not same_setting(ran_with[key], value):
            raise CorkitError(f"stage '{name}': pin {key}={value!r} but its run trained with "
                              f"{key}={ran_with[key]!r} ({path})")


def same_setting(a: Any, b: Any) -> bool:
    """Two values of a setting compared as settings: -1 and -1.0 are one value, [64, 64] and
    (64, 64) one list, True and 1 not."""
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        return len(a) == len(b) and all(same_setting(x, y) for x, y in zip(a, b))
    numbers = (int, float)
    if isinstance(a, numbers) and isinstance(b, numbers) and not isinstance(a, bool) and not isinstance(b, bool):
        return float(a) == float(b)
    return type(a) is type(b) and a == b
