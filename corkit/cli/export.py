"""``corkit export``: a trained policy as one ONNX or TorchScript file (see corkit.export)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from corkit.cli.common import console, print_json


def export_command(
    run: Annotated[Optional[Path], typer.Option("--run", help="Run directory (its latest checkpoint).")] = None,
    checkpoint: Annotated[Optional[Path], typer.Option("--checkpoint", help="A checkpoint file instead of a run.")] = None,
    fmt: Annotated[str, typer.Option("--format", help="onnx (onnxruntime, no torch needed to run it) or torchscript (libtorch).")] = "onnx",
    out: Annotated[Optional[Path], typer.Option("--out", "-o", help="The file to write (its folder is created if missing).")] = None,
    verify: Annotated[bool, typer.Option("--verify/--no-verify", help="Run the file on a batch of observations against the corkit policy before writing it.")] = True,
    json_out: Annotated[bool, typer.Option("--json", help="Print the result (metadata, size, parity) as JSON.")] = False,
) -> None:
    """Export the deterministic policy, its observation normaliser folded in, ending in env actions.

    Input `obs`: (batch, obs_dim) float32 raw observations; output `action`: (batch, act_dim) in the task's bounds. The metadata names the env, dims, action bounds, algorithm, policy id, source checkpoint sha256 and corkit version. The file is checked against the policy (max |Δ| < 1e-5) before it is renamed into place; `--out` in a missing folder creates the folder. `examples/run_exported_policy.py` runs an ONNX file with onnxruntime alone.
    """
    from corkit.export import ExportConfig, run_export

    cfg = ExportConfig(run=run, checkpoint=checkpoint, format=fmt, out=out, verify=verify)
    result = run_export(cfg)
    if json_out:
        print_json(result.to_json())
        return
    meta = result.metadata
    console.print(f"exported {meta['policy_id']} ({meta['algo']} on {meta['env_id']}, obs {meta['obs_dim']} → "
                  f"action {meta['act_dim']}) to {result.out} [{result.format}, {result.size_bytes:,} bytes]",
                  highlight=False, soft_wrap=True)
    if result.max_abs_diff is not None:
        console.print(f"parity with the corkit policy: max |Δ| = {result.max_abs_diff:.2g} on "
                      f"{result.verified_on} observations (< 1e-5)", highlight=False)
    for folder in result.created_dirs:
        console.print(f"created folder {folder}", style="dim", highlight=False)
