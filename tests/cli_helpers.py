"""Assertions shared by the CLI tests."""

import json


def one_error_line(res) -> str:
    """The single `error:` line of a failed command (exit 2, no traceback)."""
    lines = [ln for ln in res.output.strip().splitlines() if ln.strip()]
    assert res.exit_code == 2 and len(lines) == 1 and "Traceback" not in res.output, res.output
    return lines[0]


def json_output(res) -> dict:
    """The JSON object a successful ``--json`` command printed (after any progress lines)."""
    assert res.exit_code == 0, res.output
    return json.loads(res.output[res.output.index("{"):])
