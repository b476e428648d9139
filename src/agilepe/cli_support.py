"""What every `agilepe` command shares at its edges, before and after the computing.

- Output paths are checked before any work starts (`check_out_dir`, `check_out_file`): an
  existing file where a folder goes, a folder that holds something other than a run, a file
  that would be overwritten, a suffix the writer cannot honour, a folder that cannot be
  written. Every refusal is a `ConfigError` naming the flag (exit code 2).
- `GracefulStop`: Ctrl-C (SIGINT) and SIGTERM (`timeout`, `kill`, a scheduler's preemption)
  ask a training loop to stop after the iteration in progress, so it can checkpoint; a second
  signal stops at once.
- `enable_compilation_cache`: JAX's persistent compilation cache in a user cache folder.

This module imports nothing of AgilePE but its config errors, so every command module can use
it without an import cycle.
"""

from __future__ import annotations

import contextlib
import math
import os
import signal
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

from agilepe.config import ConfigError

TRAIN_MARKER = "config.yaml"
"""The file that makes a folder an `agilepe train` run."""
LEAGUE_MARKER = "league.yaml"
"""The file that makes a folder an `agilepe league` (or `agilepe demo`) run."""


def run_kind(path: str | os.PathLike) -> str | None:
    """ "league", "train", or None: what kind of run the folder `path` holds."""
    p = Path(path)
    if (p / LEAGUE_MARKER).is_file():
        return "league"
    if (p / TRAIN_MARKER).is_file() or (p / "checkpoints" / "latest").is_file():
        return "train"
    return None


def _nearest_existing(path: Path) -> Path:
    p = path.absolute()
    while not p.exists() and p != p.parent:
        p = p.parent
    return p


def check_writable(path: str | os.PathLike, flag: str) -> None:
    """Refuse `path` (a folder to create or fill) when its nearest existing folder is not
    writable, or a file stands where a folder must go; nothing is left behind by the probe."""
    path = Path(path)
    base = _nearest_existing(path)
    if not base.is_dir():
        where = "" if base == path.absolute() else f" ({base} is a file)"
        raise ConfigError(f"{flag} {path}: a file is in the way of the output folder{where}")
    try:
        fd, probe = tempfile.mkstemp(dir=base, prefix=".agilepe-write-test.")
    except OSError as e:
        raise ConfigError(
            f"{flag} {path}: cannot write in {base} ({e.strerror}); choose another {flag}"
        ) from None
    os.close(fd)
    with contextlib.suppress(OSError):
        os.unlink(probe)


def check_out_dir(path: str | os.PathLike, flag: str = "--out", kind: str = "train") -> Path:
    """A new run folder: absent, or an empty folder, and writable; otherwise a clear refusal.

    A folder that already holds a run of `kind` is pointed at `--resume`; one holding the other
    kind of run, or anything else, is refused (nothing is written among the user's files).
    """
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise ConfigError(f"{flag} {path}: is a file, not a folder; choose another {flag}")
    if path.is_dir():
        found = run_kind(path)
        if found == kind:
            command = "league" if kind == "league" else "train"
            raise ConfigError(
                f"{path} already holds a {found} run: continue it with "
                f"`agilepe {command} --resume {path}`, or choose another {flag}"
            )
        if found is not None:
            raise ConfigError(
                f"{flag} {path}: holds no {kind} run (it is a {found} run); choose another {flag}"
            )
        if any(path.iterdir()):
            raise ConfigError(
                f"{flag} {path}: the folder is not empty and holds no run; "
                f"move its files away or choose another {flag}"
            )
    check_writable(path, flag)
    return path


def check_run_dir(path: str | os.PathLike, flag: str, kind: str) -> Path:
    """An existing run folder of `kind` to read or continue; otherwise a clear refusal."""
    path = Path(path)
    if not path.exists():
        raise ConfigError(f"{flag} {path}: no such directory")
    if not path.is_dir():
        raise ConfigError(f"{flag} {path}: is a file, not a run directory")
    found = run_kind(path)
    if found is None:
        what = "train run (no config.yaml)" if kind == "train" else "league (no league.yaml)"
        raise ConfigError(f"{flag} {path}: not a {what}")
    if found != kind:
        if flag == "--resume":
            command = "league" if found == "league" else "train"
            raise ConfigError(
                f"{flag} {path}: this is a {'league' if found == 'league' else 'train'} run: "
                f"continue it with `agilepe {command} --resume {path}`"
            )
        raise ConfigError(f"{flag} {path}: this is an `agilepe {found}` run, not a {kind} run")
    return path


def check_out_file(
    path: str | os.PathLike, flag: str, suffixes: tuple[str, ...], force: bool
) -> Path:
    """A file to write: one of `suffixes`, in a writable folder, not overwriting without force."""
    path = Path(path)
    if path.suffix.lower() not in suffixes:
        allowed = ", ".join(suffixes)
        got = f"suffix {path.suffix!r}" if path.suffix else "no suffix"
        raise ConfigError(f"{flag} {path}: {got}; the file must end in one of {allowed}")
    if path.is_dir():
        raise ConfigError(f"{flag} {path}: is a folder; name a file such as {path}/replay.png")
    if path.exists() and not force:
        raise ConfigError(f"{flag} {path}: the file exists; pass --force to overwrite it")
    check_writable(path.parent, flag)
    return path


def refuse_existing(paths: list[Path], flag: str, force: bool) -> None:
    """Refuse to overwrite any of `paths` unless --force."""
    found = [str(p) for p in paths if p.exists()]
    if found and not force:
        raise ConfigError(
            f"{flag}: would overwrite {', '.join(found)}; pass --force to replace them, "
            f"or choose another {flag}"
        )


def checked(convert: Callable[[str], Any], ok: Callable[[Any], bool], rule: str):
    """argparse type: `convert` the text, then refuse it unless `ok(value)`, saying `rule`."""
    import argparse

    noun = "an integer" if convert is int else "a number"

    def parse(text: str):
        try:
            value = convert(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not {noun}") from None
        if not ok(value):
            raise argparse.ArgumentTypeError(f"{value if convert is int else text} {rule}")
        return value

    return parse


def number(lo: float, hi: float, unit: str = "") -> Callable[[str], float]:
    """argparse type: a finite number in [lo, hi] (nan, inf and text get a message)."""
    rule = f"is out of range: must be in [{lo:g}, {hi:g}]{unit}"
    return checked(float, lambda v: math.isfinite(v) and lo <= v <= hi, rule)


def integer(lo: int, hi: int) -> Callable[[str], int]:
    """argparse type: an integer in [lo, hi]."""
    return checked(int, lambda v: lo <= v <= hi, f"is out of range: must be in [{lo}, {hi}]")


SEED_MAX = 2**31 - 1

seed: Callable[[str], int] = integer(0, SEED_MAX)
"""argparse type of --seed: an integer in [0, 2**31 - 1]."""


RECEIVED: list[int] = []
"""Stop signals this process received (`agilepe.cli` and `GracefulStop` record them)."""


class GracefulStop:
    """Within `with GracefulStop() as stop:`, SIGINT and SIGTERM set `stop.requested`.

    The training loop polls `stop.requested` between iterations and checkpoints before it
    returns; a second signal raises KeyboardInterrupt at once (nothing more is saved). The
    previous handlers are restored on exit. Outside the main thread it does nothing.
    """

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self, note: str = "stopping after this iteration to save a checkpoint") -> None:
        self.note = note
        self.signum: int | None = None
        self._previous: dict[int, object] = {}

    @property
    def requested(self) -> bool:
        """Whether a stop signal arrived."""
        return self.signum is not None

    @property
    def name(self) -> str:
        """The signal's name ("SIGINT", "SIGTERM"), or "" before any."""
        return signal.Signals(self.signum).name if self.signum else ""

    @property
    def exit_code(self) -> int:
        """128 + the signal number, the shell's convention (130 for Ctrl-C, 143 for SIGTERM)."""
        return 128 + (self.signum or signal.SIGINT)

    def _handle(self, signum, frame) -> None:
        RECEIVED.append(signum)
        if self.signum is not None:
            raise KeyboardInterrupt
        self.signum = signum
        print(
            f"\n{signal.Signals(signum).name}: {self.note} (again to quit without saving)",
            file=sys.stderr,
        )

    def __enter__(self) -> GracefulStop:
        import threading

        if threading.current_thread() is threading.main_thread():
            for s in self.SIGNALS:
                self._previous[s] = signal.signal(s, self._handle)
        return self

    def __exit__(self, *exc) -> None:
        for s, h in self._previous.items():
            signal.signal(s, h)
        self._previous.clear()


CACHE_ENV = "AGILEPE_COMPILE_CACHE"
"""Environment variable: a folder for the compilation cache, or "0" / "off" to turn it off."""


def cache_dir() -> Path | None:
    """The persistent compilation cache folder, or None when it is turned off."""
    value = os.environ.get(CACHE_ENV, "").strip()
    if value.lower() in ("0", "off", "false", "no"):
        return None
    if value:
        return Path(value).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "agilepe" / "jax"


def enable_compilation_cache() -> Path | None:
    """Point JAX's persistent compilation cache at `cache_dir()`; None if off or unusable.

    Every compiled program is stored, so the second start of a command loads them instead of
    compiling again (a few MB per command; delete the folder to reclaim it: JAX's size limit,
    `jax_compilation_cache_max_size`, turned the cache off here). A cache folder that cannot
    be created or written turns the cache off silently: it only ever saves time.
    """
    path = cache_dir()
    if path is None:
        return None
    try:
        path.mkdir(parents=True, exist_ok=True)
        if not os.access(path, os.W_OK):
            return None
    except OSError:
        return None
    import jax

    jax.config.update("jax_compilation_cache_dir", str(path))
    # Every program, however quick to compile: a start compiles hundreds of small ones (the
    # networks' initialization, eager array ops), which together took most of a tiny
    # `train`'s start (measured: 20 s with only programs over 0.5 s cached, 6.5 s with all).
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    return path


def run_to_end(
    loop: Callable[[Callable[[], bool]], None],
    done: Callable[[], bool],
    latest: Callable[[], Any],
    resume: str,
    detail: Callable[[], str] = lambda: "",
) -> int | None:
    """Run `loop(should_stop)` under `GracefulStop`; None once `done()`, else (after Ctrl-C or
    SIGTERM, having named the `latest()` checkpoint and the `resume` command) the exit code."""
    stop = GracefulStop()
    try:
        with stop:
            loop(lambda: stop.requested)
    except KeyboardInterrupt:
        print(
            f"\ninterrupted without saving; the latest checkpoint is {latest() or 'none'}: "
            f"continue with `{resume}`",
            file=sys.stderr,
        )
        return stop.exit_code
    if stop.requested and not done():
        print(
            f"\n{stop.name}: saved {latest()}{detail()}; continue with `{resume}`",
            file=sys.stderr,
        )
        return stop.exit_code
    return None
