"""A run's folder: the episode log (JSON lines), the checkpoint, the best model."""

from __future__ import annotations

import json
from pathlib import Path

from rlnav.runtime import LineLog, atomic_write


class RunFiles:
    """A run's folder: the episode log (JSON lines), the checkpoint, the best model (``out``)."""

    def __init__(self, run_dir, out: str | None = None):
        self.dir = Path(run_dir)
        self.dir.mkdir(parents=True, exist_ok=True)
        self.log_path = self.dir / "episodes.jsonl"
        self.ckpt_path = self.dir / "checkpoint.rlnav-ckpt"
        self.out = Path(out) if out else self.dir / "best.rlnav"
        self._log = None

    def log(self, record: dict) -> None:
        if self._log is None:
            self._log = open(self.log_path, "a", buffering=1)
        self._log.write(json.dumps(record, separators=(",", ":")) + "\n")

    def save_checkpoint(self, data: bytes) -> None:
        atomic_write(self.ckpt_path, data)

    def load_checkpoint(self) -> bytes | None:
        return self.ckpt_path.read_bytes() if self.ckpt_path.is_file() else None

    def save_model(self, data: bytes) -> bool:
        """Write the kept model; True once it is written."""
        atomic_write(self.out, data)
        return True

    def close(self) -> None:
        if self._log is not None:
            self._log.close()
            self._log = None


class GuardedRunFiles(RunFiles):
    """A run's files for a trainer that must outlive its disk: a write that fails is said in one line
    (which file, the system's reason: ``No space left on device``), counted in ``failures`` and tried
    again, while learning goes on in memory.

    - episodes.jsonl: whole lines only (:class:`rlnav.runtime.LineLog`); records that could not be
      written are kept (8 MB at most, the oldest dropped and counted) and written first with the next one;
    - the checkpoint: written atomically, so the last good one stays whole; tried again at the next one.
      It has first claim on space that comes back: while it fails, records are only kept, and they
      are written once it goes through (else the log's backlog can take the space it needs);
    - the best model (the greedy evaluation writes it): the previous one stays, the next evaluation
      tries again."""

    KINDS = {"checkpoint": "checkpoint", "episodes_log": "episode log", "best_model": "best model"}

    def __init__(self, run_dir, out: str | None = None, say=print):
        super().__init__(run_dir, out)
        self.say = say
        self.lines = LineLog(self.log_path)
        self.failures = {k: 0 for k in self.KINDS}
        self.failing: dict[str, str] = {}      # kind -> reason, while its last write failed
        self.last_error: str | None = None

    def failed(self, kind: str, path, err: OSError, then: str) -> None:
        self.failures[kind] += 1
        n = self.failures[kind]
        reason = err.strerror or str(err)
        self.failing[kind] = reason
        self.last_error = f"{path}: {reason}"
        if n & (n - 1) == 0:    # the 1st, 2nd, 4th... failure: a full disk cannot flood the log
            self.say(f"[rlnav] trainer: could not write {path}: {reason} (failed write {n} of the "
                     f"{self.KINDS[kind]}); {then}", flush=True)

    def recovered(self, kind: str, path) -> None:
        if self.failing.pop(kind, None) is not None:
            self.say(f"[rlnav] trainer: {path} written again ({self.failures[kind]} failed writes so far)", flush=True)

    def log(self, record: dict) -> None:
        self.lines.append(json.dumps(record, separators=(",", ":")), write=False)
        if "checkpoint" not in self.failing:    # while it fails, the checkpoint gets the space first
            self._write_log("records kept in memory, written with the next episode")

    def _write_log(self, then: str) -> None:
        try:
            self.lines.flush()
        except OSError as e:
            self.failed("episodes_log", self.log_path, e, f"{len(self.lines.pending)} {then}")
        else:
            self.recovered("episodes_log", self.log_path)

    def save_checkpoint(self, data: bytes) -> None:
        try:
            super().save_checkpoint(data)
        except OSError as e:
            self.failed("checkpoint", self.ckpt_path, e,
                        "the last good checkpoint is kept; training goes on in memory, the next checkpoint tries again")
        else:
            if "checkpoint" in self.failing:    # the records held back for it go now
                self.recovered("checkpoint", self.ckpt_path)
                self._write_log("records kept in memory, written with the next episode")

    def save_model(self, data: bytes) -> bool:
        try:
            super().save_model(data)
        except OSError as e:
            self.failed("best_model", self.out, e, f"the previous best model {self.out} is kept; the next "
                        "evaluation tries again")
            return False
        self.recovered("best_model", self.out)
        return True

    def unwritten(self) -> list[str]:
        """What a trainer stopping now would lose, in words (empty when every write went through)."""
        out = []
        if "checkpoint" in self.failing:
            out.append(f"the final checkpoint ({self.ckpt_path}: {self.failing['checkpoint']}; the last good one stays)")
        if self.lines.pending or self.lines.lost:
            out.append(f"{len(self.lines.pending) + self.lines.lost} episode records of {self.log_path}")
        return out

    def close(self) -> None:
        self._write_log("records are lost")
        self.lines.close()
        super().close()
