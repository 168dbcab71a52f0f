"""A GRBL 1.1 client over pyserial (a port path or any pyserial URL).

A reader thread splits what GRBL sends into response messages (`ok`, `error:N`), which
pair one-to-one with the lines sent, and push messages (status reports, `ALARM:N`, the
banner, `[MSG:...]`, `$x=val`, `[G54:...]`). Lines go out by send-response (the default,
GRBL's recommendation) or by character counting against the 128-byte receive buffer.
Realtime bytes (`?`, `!`, `~`, 0x18) are written between lines, never inside one.

GRBL 1.1h's timing around resets and alarms (grbl/report.c `report_alarm_message`, protocol.c
`protocol_exec_rt_system`, stepper.c `st_go_idle`): a reset that stops motion answers ALARM:3
after the $1 ms stepper dwell, then waits 500 ms before the banner; after ALARM:1 or 2 GRBL
waits 500 ms, prints `[MSG:Reset to continue]` and drops every reset sent before that message.
"""

import dataclasses
import queue
import re
import threading
import time
from typing import Callable

import serial

from drake_cath.actuation.grbl_codes import (GrblAlarm, GrblError, GrblNoBanner, GrblPortLost,
                                             GrblTimeout)
from drake_cath.core.errors import ActuationError

RX_BUFFER_BYTES = 128
MAX_LINE_CHARS = 80
STATUS_QUERY, FEED_HOLD, CYCLE_RESUME, SOFT_RESET = b"?", b"!", b"~", b"\x18"
_REALTIME_NAMES = {STATUS_QUERY: "?", FEED_HOLD: "!", CYCLE_RESUME: "~", SOFT_RESET: "0x18"}
_BANNER = re.compile(r"^Grbl (\S+) \['\$' for help\]$")
RESET_TO_CONTINUE = "[MSG:Reset to continue]"
# A reset that stops motion answers within $1 (at most 255 ms) + 500 ms; this leaves margin.
RESET_ANSWER_S = 1.0
ALARM_MESSAGE_DELAY_S = 0.5  # report.c report_alarm_message: delay_ms(500)


@dataclasses.dataclass(frozen=True)
class GrblStatus:
    state: str  # Idle, Run, Hold, Jog, Alarm, Door, Check, Home, Sleep
    substate: int | None  # Hold:0 = hold complete, Hold:1 = decelerating
    mpos: tuple[float, ...]
    wco: tuple[float, ...] | None  # present in some reports only
    feed: float
    raw: str
    # report.c's `|A:` letters (S/C spindle, F flood, M mist), "" when `|Ov:` came without
    # them (all off), None when the report had no `|Ov:` (not reported).
    accessories: str | None = None

    @property
    def is_stopped(self) -> bool:
        return self.state in ("Idle", "Alarm", "Check", "Sleep") or (
            self.state == "Hold" and self.substate == 0)


def parse_status(text: str) -> GrblStatus:
    fields = text.strip("<>").split("|")
    state, _, sub = fields[0].partition(":")
    values = {}
    accessories = None
    for field in fields[1:]:
        name, _, data = field.partition(":")
        if name == "A":
            accessories = data
            continue
        values[name] = tuple(float(v) for v in data.split(",")) if data else ()
    if accessories is None and "Ov" in values:
        accessories = ""
    if "MPos" not in values:
        raise ActuationError(f"GRBL status '{text}' has no MPos: set $10=1 "
                             "(drake-cath execute --apply-settings).")
    return GrblStatus(state=state, substate=int(sub) if sub else None, mpos=values["MPos"],
                      wco=values.get("WCO"), feed=(values.get("FS") or values.get("F") or (0,))[0],
                      raw=text, accessories=accessories)


LogCallback = Callable[[str, str], None]  # (direction "tx" | "rx" | "rt", text)


class GrblClient:
    """One connection to a GRBL 1.1 controller; see the module docstring."""

    def __init__(self, url: str, *, baud: int = 115200, log: LogCallback | None = None,
                 banner_timeout_s: float = 2.5, response_timeout_s: float = 10.0):
        self.url, self.baud = url, baud
        self.banner_timeout_s, self.response_timeout_s = banner_timeout_s, response_timeout_s
        self._log = log or (lambda direction, text: None)
        self._serial = None
        self._write_lock = threading.Lock()
        self._responses: queue.Queue = queue.Queue()
        self._statuses: queue.Queue = queue.Queue()
        self._banners: queue.Queue = queue.Queue()
        self._messages: queue.Queue = queue.Queue()  # [MSG:...] feedback lines
        self._pushes: list[str] = []
        self._lost: Exception | None = None
        self._reader = None
        self.alarm: int | None = None
        self.connect_alarms: list[int] = []  # alarms the connect-time soft reset raised
        self.banner = ""
        self.wco = (0.0, 0.0, 0.0)
        self.last_status: GrblStatus | None = None

    # -- connection ------------------------------------------------------------------------
    def connect(self) -> str:
        """Opens the port and waits for the banner, soft-resetting once if none comes; the
        alarms that reset raised (ALARM:3: the board was moving) are kept in connect_alarms
        for the caller to report, and nothing is unlocked."""
        try:
            self._serial = serial.serial_for_url(self.url, baudrate=self.baud, timeout=0.05,
                                                 write_timeout=2.0, exclusive=True)
        except (serial.SerialException, OSError, ValueError) as e:
            raise ActuationError(f"cannot open {self.url}: {e}. Check the cable and the port "
                                 "(ls /dev/ttyACM* /dev/ttyUSB*), that no other program holds "
                                 "it, and that you are in the dialout group.") from None
        self._reader = threading.Thread(target=self._read_loop, name="grbl-reader", daemon=True)
        self._reader.start()
        banner = self._wait_banner(self.banner_timeout_s)
        if banner is None:
            self._log("event", f"no banner within {self.banner_timeout_s} s: soft reset")
            banner, self.connect_alarms = self._reset_once(self.banner_timeout_s + RESET_ANSWER_S)
        if self.connect_alarms:
            self._log("event", "the connect-time soft reset raised ALARM:" + ",".join(
                str(a) for a in self.connect_alarms) + ": the controller was moving")
        if banner is None and self.connect_alarms:
            self.close()
            raise GrblTimeout(
                f"{self.url} answered the connect-time soft reset with ALARM:"
                f"{self.connect_alarms[0]} but sent no banner: it was moving and its position "
                "is no longer trusted; power it down, check it, and reconnect.")
        if banner is None:
            self.close()
            raise GrblNoBanner(
                f"no GRBL banner from {self.url} within {self.banner_timeout_s} s, nor after a "
                f"soft reset: check that the board runs GRBL 1.1 at {self.baud} baud, the USB "
                "cable, and the port; nothing was sent to the robot.")
        version = _BANNER.match(banner).group(1)
        if not version.startswith("1.1"):
            self.close()
            raise ActuationError(f"{self.url} runs Grbl {version}; this tool speaks GRBL 1.1: "
                                 "flash GRBL 1.1h (hardware/README.md).")
        self.banner = banner
        time.sleep(0.05)  # let an '$X to unlock' message that follows the banner arrive
        self._drain(self._responses)
        self.refresh_work_offset()
        return banner

    def close(self):
        if self._serial is not None:
            try:
                self._serial.close()
            except (serial.SerialException, OSError):
                pass
        if self._reader is not None and self._reader is not threading.current_thread():
            self._reader.join(timeout=1)
        self._serial = None

    def __enter__(self):
        self.connect()
        return self

    def __exit__(self, *exc):
        self.close()

    def _wait_banner(self, timeout_s: float) -> str | None:
        try:
            return self._banners.get(timeout=timeout_s)
        except queue.Empty:
            self._check_lost()
            return None

    # -- reading ---------------------------------------------------------------------------
    def _read_loop(self):
        buffer = b""
        while self._serial is not None:
            try:
                chunk = self._serial.read(max(1, self._serial.in_waiting))
            except (serial.SerialException, OSError, TypeError, AttributeError) as e:
                if self._serial is not None:
                    self._lost = e
                    self._responses.put(("lost", str(e)))
                    self._statuses.put(None)
                return
            buffer += chunk
            while b"\n" in buffer:
                raw, buffer = buffer.split(b"\n", 1)
                line = raw.decode("ascii", "replace").strip()
                if line:
                    self._dispatch(line)

    def _dispatch(self, line: str):
        self._log("rx", line)
        if line == "ok" or line.startswith("error:"):
            self._responses.put(("ok", None) if line == "ok" else ("error", int(line[6:])))
        elif line.startswith("<") and line.endswith(">"):
            status = parse_status(line)
            if status.wco is not None:
                self.wco = status.wco
            self.last_status = status
            self._statuses.put(status)
        elif line.startswith("ALARM:"):
            self.alarm = int(line[6:])
            self._responses.put(("alarm", self.alarm))
        elif _BANNER.match(line):
            self._banners.put(line)
            self._responses.put(("banner", line))
        else:
            if line.startswith("[MSG:"):
                self._messages.put(line)
            self._pushes.append(line)

    def _check_lost(self):
        if self._lost is not None:
            raise GrblPortLost(f"the serial port {self.url} vanished ({self._lost}).")

    # -- writing ---------------------------------------------------------------------------
    def _write(self, data: bytes):
        self._check_lost()
        if self._serial is None:
            raise GrblPortLost(f"the serial port {self.url} is not open.")
        try:
            with self._write_lock:
                self._serial.write(data)
        except (serial.SerialException, OSError) as e:
            self._lost = e
            raise GrblPortLost(f"the serial port {self.url} vanished ({e}).") from None

    def realtime(self, command: bytes):
        """`?`, `!`, `~` or 0x18: acted on at once by GRBL, never acknowledged."""
        self._log("rt", _REALTIME_NAMES[command])
        self._write(command)

    def feed_hold(self):
        self.realtime(FEED_HOLD)

    def resume(self):
        self.realtime(CYCLE_RESUME)

    def soft_reset(self, timeout_s: float | None = None) -> list[int]:
        """Sends 0x18 and waits for the banner, once more if none came (a reset GRBL dropped);
        returns the alarm codes GRBL pushed meanwhile (ALARM:3: it was moving)."""
        wait = timeout_s or self.banner_timeout_s + RESET_ANSWER_S
        alarms = []
        for attempt in range(2):
            banner, pushed = self._reset_once(wait)
            alarms += pushed
            if banner is not None:
                return alarms
            self._log("event", f"no banner within {wait:.2f} s of the soft reset"
                      + ("; resetting once more" if attempt == 0 else ""))
        raise GrblTimeout(f"no banner from {self.url} after two soft resets: power the "
                          "controller down if the robot is moving.")

    def recover_from_alarm(self, timeout_s: float | None = None) -> list[int]:
        """After ALARM:N, resets GRBL once it can take a reset: ALARM:1/2 lock it up after
        a 500 ms delay that drops any reset sent meanwhile, so this waits for its
        '[MSG:Reset to continue]' first; after other alarms GRBL resets itself (its banner
        comes without a reset). Returns the alarms pushed by the reset."""
        deadline = time.monotonic() + (timeout_s or ALARM_MESSAGE_DELAY_S + RESET_ANSWER_S)
        while time.monotonic() < deadline:
            try:
                message = self._messages.get(timeout=0.02)
            except queue.Empty:
                self._check_lost()
                if not self._banners.empty():
                    self._drain(self._banners)
                    self._log("event", "the controller reset itself after the alarm")
                    time.sleep(0.05)
                    return []
                continue
            if message == RESET_TO_CONTINUE:
                break
        else:
            self._log("event", f"no '{RESET_TO_CONTINUE}' after ALARM:{self.alarm}: "
                      "resetting anyway")
        return self.soft_reset()

    def _reset_once(self, wait_s: float) -> tuple[str | None, list[int]]:
        """0x18, then the banner (or None after `wait_s`) and the alarms pushed before it."""
        self._drain(self._banners)
        self._drain(self._responses)
        self._drain(self._messages)
        self.realtime(SOFT_RESET)
        deadline = time.monotonic() + wait_s
        alarms = []
        while time.monotonic() < deadline:
            try:
                kind, value = self._responses.get(timeout=0.02)
            except queue.Empty:
                self._check_lost()
                continue
            if kind == "alarm":
                alarms.append(value)
            elif kind == "banner":
                self._drain(self._banners)
                time.sleep(0.05)  # the '$X to unlock' message that follows the banner
                return value, alarms
            elif kind == "lost":
                self._check_lost()
        return None, alarms

    @staticmethod
    def _drain(q: queue.Queue):
        while True:
            try:
                q.get_nowait()
            except queue.Empty:
                return

    def send(self, line: str, *, timeout_s: float | None = None, poll_status_s: float = 0.0,
             on_status: Callable[[GrblStatus], None] | None = None) -> list[str]:
        """Send-response: one line, its push messages (e.g. `$$` output) until its `ok`."""
        self.stream([line], timeout_s=timeout_s, poll_status_s=poll_status_s, on_status=on_status)
        pushes, self._pushes = self._pushes, []
        return pushes

    def stream(self, lines: list[str], *, character_counting: bool = False,
               timeout_s: float | None = None, poll_status_s: float = 0.0,
               on_status: Callable[[GrblStatus], None] | None = None):
        """Sends `lines`, each acknowledged; with character counting several may be in flight."""
        budget = RX_BUFFER_BYTES - 1 if character_counting else 0
        in_flight: list[tuple[str, int]] = []
        pending = list(lines)
        timeout_s = self.response_timeout_s if timeout_s is None else timeout_s
        self._pushes = []
        while pending or in_flight:
            while pending and (not in_flight or
                               sum(n for _, n in in_flight) + len(pending[0]) + 1 <= budget):
                line = pending.pop(0)
                if len(line) + 1 > MAX_LINE_CHARS:
                    raise ActuationError(f"line '{line}' exceeds GRBL's {MAX_LINE_CHARS} "
                                         "characters (internal error).")
                self._log("tx", line)
                self._write((line + "\n").encode("ascii"))
                in_flight.append((line, len(line) + 1))
            kind, value = self._wait_response(timeout_s, poll_status_s, on_status,
                                              in_flight[0][0])
            line, _ = in_flight.pop(0)
            if kind == "error":
                raise GrblError(value, line)

    def write_line(self, line: str):
        """Sends one line without waiting for its answer: take it with `poll_response`. For
        driving several boards at once (each one's `G4 P0` pending together)."""
        if len(line) + 1 > MAX_LINE_CHARS:
            raise ActuationError(f"line '{line}' exceeds GRBL's {MAX_LINE_CHARS} characters "
                                 "(internal error).")
        self._log("tx", line)
        self._write((line + "\n").encode("ascii"))

    def poll_response(self, line: str, wait_s: float = 0.0) -> bool:
        """True once the `ok` of `line` (sent by `write_line`) came; False if not yet. Raises
        as `send` does on error:N, ALARM:N, a reset board or a lost port."""
        try:
            kind, value = self._responses.get(timeout=wait_s) if wait_s else \
                self._responses.get_nowait()
        except queue.Empty:
            self._check_lost()
            return False
        return self._answer(kind, value, line)

    def _answer(self, kind, value, line) -> bool:
        if kind == "ok":
            return True
        if kind == "error":
            raise GrblError(value, line)
        self._raise_if_interrupted(kind, value, line)
        self._check_lost()
        return False

    @staticmethod
    def _raise_if_interrupted(kind, value, line):
        """An alarm, or a reset (its banner), while `line` waits for its answer ends the wait."""
        if kind == "alarm":
            raise GrblAlarm(value)
        if kind == "banner":
            raise ActuationError(f"the controller reset itself while '{line}' was pending "
                                 f"({value}): check its power and the USB cable.")

    def _wait_response(self, timeout_s, poll_status_s, on_status, line):
        deadline = time.monotonic() + timeout_s
        next_poll = time.monotonic() + poll_status_s if poll_status_s else float("inf")
        while True:
            now = time.monotonic()
            if now > deadline:
                raise GrblTimeout(f"GRBL did not answer '{line}' within {timeout_s:.1f} s.")
            if now >= next_poll:
                self.realtime(STATUS_QUERY)
                next_poll = now + poll_status_s
            try:
                kind, value = self._responses.get(timeout=0.02)
            except queue.Empty:
                if on_status is not None:
                    while not self._statuses.empty():
                        status = self._statuses.get_nowait()
                        if status is not None:
                            on_status(status)
                continue
            if kind in ("ok", "error"):
                return kind, value
            self._raise_if_interrupted(kind, value, line)
            self._check_lost()

    # -- queries ---------------------------------------------------------------------------
    def status(self, timeout_s: float = 1.0) -> GrblStatus:
        """Sends `?` and returns the next status report (GRBL may drop a `?`: retried once)."""
        for _ in range(2):
            self._drain(self._statuses)
            self.realtime(STATUS_QUERY)
            try:
                status = self._statuses.get(timeout=timeout_s)
            except queue.Empty:
                continue
            if status is None:
                self._check_lost()
            return status
        self._check_lost()
        raise GrblTimeout(f"no status report from {self.url} within {2 * timeout_s:.1f} s.")

    def work_position(self, status: GrblStatus | None = None) -> tuple[float, ...]:
        status = status or self.status()
        return tuple(m - o for m, o in zip(status.mpos, self.wco))

    def refresh_work_offset(self) -> tuple[float, ...]:
        """WCO = G54 + G92 from `$#` (status reports carry WCO only now and then)."""
        offsets = {}
        for line in self.send("$#"):
            match = re.match(r"^\[(G5[4-9]|G28|G30|G92|TLO|PRB):([^\]]*)\]$", line)
            if match:
                offsets[match.group(1)] = tuple(float(v) for v in match.group(2).split(":")[0]
                                                .split(","))
        g54, g92 = offsets.get("G54", (0.0,) * 3), offsets.get("G92", (0.0,) * 3)
        self.wco = tuple(a + b for a, b in zip(g54, g92))
        return self.wco

    def read_settings(self) -> dict[int, float]:
        settings = {}
        for line in self.send("$$"):
            match = re.match(r"^\$(\d+)=([-+]?[\d.]+)$", line)
            if match:
                settings[int(match.group(1))] = float(match.group(2))
        return settings

    def write_setting(self, number: int, value_text: str):
        """`$N=value` by send-response (GRBL writes EEPROM with interrupts off)."""
        self.send(f"${number}={value_text}")

    def unlock(self):
        self.send("$X")
        self.alarm = None
