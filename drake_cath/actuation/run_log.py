"""The JSONL run log: every line sent, every response, and the run's events, with timestamps and
the plan step; and the state a `--resume` continues from.

Each record is one JSON object per line: `t` (Unix seconds), `iso` (UTC), `kind`, `step`
(the plan step being executed, or null before the plan), plus kind-specific fields:
`tx` / `rx` / `rt` (`board`, `text`: a line sent, a line received, a realtime byte), `event`
(`text`), `session` (plan, plan_sha256, robot, robot_sha256, ports), `zero` (work origin set
at V(0) on every board), `position_set` (work positions set from the log), `step_start`
(`move`, `substep`, `target`), `step_done` (`move`, `substep`, `wpos`, `mpos`), `stop`
(`reason`, `position_known`, `wpos`, `boards`, `message`), `complete`, `connect_failed`
(`message`; nothing was sent). A move is one quasi-static sub-step of a plan step on every
board; `wpos` and `mpos` map each board's name to its axes' positions.
Every record is flushed as written; step_done and stop are also fsync'ed, so a crash
or a pulled cable leaves the log readable up to the last acknowledged step.
"""

import dataclasses
import datetime
import hashlib
import json
import os
import time
from pathlib import Path

from drake_cath.core.errors import ActuationError


def file_sha256(path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


class RunLog:
    def __init__(self, path):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.path, "a", encoding="utf-8")
        self.step: int | None = None

    def write(self, kind: str, durable: bool = False, **fields):
        now = time.time()
        record = {"t": round(now, 6),
                  "iso": datetime.datetime.fromtimestamp(now, datetime.UTC).isoformat(
                      timespec="milliseconds"),
                  "kind": kind, "step": self.step, **fields}
        self._file.write(json.dumps(record) + "\n")
        self._file.flush()
        if durable:
            os.fsync(self._file.fileno())

    def serial_callback(self, board: str):
        """For GrblClient(log=...): one record per line sent to or received from `board`."""
        return lambda direction, text: self.write(direction, board=board, text=text)

    def close(self):
        if not self._file.closed:
            self._file.flush()
            self._file.close()


def read_log(path) -> list[dict]:
    """All complete records; a last line cut short by a crash is ignored."""
    path = Path(path)
    if not path.is_file():
        raise ActuationError(f"run log not found: {path}")
    records = []
    lines = path.read_text(encoding="utf-8").splitlines()
    for number, line in enumerate(lines, start=1):
        try:
            records.append(json.loads(line))
        except json.JSONDecodeError:
            if number == len(lines):
                break
            raise ActuationError(f"{path}:{number} is not a JSON record: is it a drake-cath "
                                 "execute log?") from None
    return records


@dataclasses.dataclass
class ResumeState:
    plan_sha256: str | None
    robot_sha256: str | None
    last_done_move: int | None  # None: the origin was never set (nothing moved)
    position_known: bool
    wpos: dict[str, list[float]] | None  # last known work positions per board
    completed: bool
    stop_reason: str


def resume_state(records: list[dict]) -> ResumeState:
    state = ResumeState(plan_sha256=None, robot_sha256=None, last_done_move=None,
                        position_known=True, wpos=None, completed=False, stop_reason="")
    for r in records:
        kind = r.get("kind")
        if kind == "session":
            state.plan_sha256 = r.get("plan_sha256")
            state.robot_sha256 = r.get("robot_sha256")
            state.completed = False
        elif kind == "zero":
            state.last_done_move, state.position_known, state.wpos = 0, True, None
        elif kind == "position_set":
            state.position_known, state.wpos = True, r["wpos"]
        elif kind == "step_start":
            state.position_known = False  # moving: unknown until done or a clean stop
        elif kind == "step_done":
            state.last_done_move, state.position_known = r["move"], True
            state.wpos = r["wpos"]
        elif kind == "stop":
            state.position_known = bool(r.get("position_known"))
            state.wpos = r["wpos"] if r.get("position_known") else state.wpos
            state.stop_reason = r.get("reason", "")
        elif kind == "complete":
            state.completed = True
    if state.last_done_move is None:
        state.position_known = True  # the origin was never set, so nothing was moved
    return state
