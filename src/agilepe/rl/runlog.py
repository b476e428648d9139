"""Training metrics to `run_dir/metrics.jsonl` (one JSON object per step) and TensorBoard.

Each `log(step, metrics)` call writes one line: the metrics with nested dicts flattened to
"a/b" keys, numbers as plain JSON (non-finite ones as null), plus "step" and the wall-clock
"time" (Unix seconds). Lines are flushed as they are written, so a crash loses at most the line
being written, and `read_metrics` skips such a torn last line.

A resumed run passes the step of the checkpoint it resumes from: logged steps after it belong
to the lost part of the old run and are dropped, from metrics.jsonl (rewritten atomically) and,
via TensorBoard's purge step, from the curves TensorBoard draws.
"""

from __future__ import annotations

import json
import math
import os
import time
import uuid
from pathlib import Path
from typing import Any

import numpy as np
from tensorboardX import SummaryWriter

from agilepe.rl.checkpoint import atomic_write

METRICS_FILE = "metrics.jsonl"
TB_DIR = "tb"


def flatten(metrics: dict, prefix: str = "") -> dict[str, Any]:
    """Nested dicts flattened to one level with "/"-joined keys."""
    out: dict[str, Any] = {}
    for k, v in metrics.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(flatten(v, f"{key}/"))
        else:
            out[key] = v
    return out


def _to_json(key: str, value: Any) -> int | float | str | None:
    """A metric as a JSON value: Python int or float, None for non-finite, strings as they are."""
    if value is None or isinstance(value, str):
        return value
    a = np.asarray(value)
    if a.size != 1:
        raise ValueError(f"metric {key!r} must be a scalar, got shape {a.shape}")
    x = a.reshape(()).item()
    if isinstance(x, bool):
        return int(x)
    if isinstance(x, int):
        return x
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    raise TypeError(f"metric {key!r} must be a number or a string, got {type(value).__name__}")


def _parse_lines(text: str, path: Path) -> list[dict]:
    """The records of a metrics file; a torn last line (a crash mid-write) is skipped."""
    lines = text.splitlines()
    rows = []
    for i, line in enumerate(lines):
        if not line.strip():
            continue
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError:
            if i == len(lines) - 1 and not text.endswith("\n"):
                break
            raise ValueError(f"{path} line {i + 1} is not valid JSON") from None
    return rows


def read_metrics(run_dir: str | os.PathLike) -> list[dict]:
    """All records of `run_dir/metrics.jsonl`, in order (empty if there is none yet)."""
    path = Path(run_dir) / METRICS_FILE
    try:
        text = path.read_text()
    except FileNotFoundError:
        return []
    return _parse_lines(text, path)


def _drop_torn_tail(path: Path) -> None:
    """Cut a torn last line (a crash mid-write) so that appended lines start on a fresh one."""
    with open(path, "r+b") as f:
        data = f.read()
        if data and not data.endswith(b"\n"):
            f.truncate(data.rfind(b"\n") + 1)


class RunLogger:
    """Appends metrics to `run_dir/metrics.jsonl` and (optionally) TensorBoard files in `tb/`."""

    def __init__(
        self,
        run_dir: str | os.PathLike,
        resume_from_step: int | None = None,
        tensorboard: bool = True,
    ) -> None:
        self.run_dir = Path(run_dir)
        self.run_dir.mkdir(parents=True, exist_ok=True)
        self.path = self.run_dir / METRICS_FILE
        if resume_from_step is not None and self.path.exists():
            kept = [r for r in read_metrics(self.run_dir) if r.get("step", 0) <= resume_from_step]
            atomic_write(self.path, "".join(json.dumps(r) + "\n" for r in kept).encode())
        elif self.path.exists():
            _drop_torn_tail(self.path)
        self._file = open(self.path, "a")  # closed in close()
        self._tb = None
        if tensorboard:
            # purge_step makes TensorBoard hide the old run's events from that step on.
            purge = None if resume_from_step is None else resume_from_step + 1
            # Event files are named by the second and opened "wb": a unique suffix keeps a run
            # resumed within the same second from overwriting the previous file.
            suffix = f".{os.getpid()}.{uuid.uuid4().hex[:8]}"
            self._tb = SummaryWriter(
                str(self.run_dir / TB_DIR), purge_step=purge, filename_suffix=suffix
            )

    def log(self, step: int, metrics: dict) -> dict[str, Any]:
        """Write one record for `step`; returns it as written (flattened, converted)."""
        if self._file is None:
            raise RuntimeError(f"RunLogger for {self.run_dir} is closed")
        step = int(step)
        now = time.time()
        flat = flatten(metrics)
        for reserved in ("step", "time"):
            if reserved in flat:
                raise ValueError(f"metric key {reserved!r} is reserved for the logger")
        row: dict[str, Any] = {"step": step, "time": now}
        row.update((k, _to_json(k, v)) for k, v in flat.items())
        self._file.write(json.dumps(row, allow_nan=False) + "\n")
        self._file.flush()
        if self._tb is not None:
            for k, v in flat.items():
                if isinstance(v, str) or v is None:
                    continue
                # TensorBoard draws NaN and inf, which the JSON line had to turn into null.
                self._tb.add_scalar(k, float(np.asarray(v).reshape(())), step, walltime=now)
        return row

    def flush(self) -> None:
        """Push buffered TensorBoard events to disk (metrics.jsonl is flushed on every line)."""
        if self._tb is not None:
            self._tb.flush()

    def close(self) -> None:
        """Flush and close both outputs; closing twice is harmless."""
        if self._file is not None:
            self._file.close()
            self._file = None
        if self._tb is not None:
            self._tb.close()
            self._tb = None

    def __enter__(self) -> RunLogger:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
