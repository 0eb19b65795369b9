"""What a trial kind gets to work with: devices by role, clock, prompts, recorder, models."""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Protocol as TypingProtocol

from handlab.models.compiled import KERNELS as _KERNELS

from .plan import PlanEntry

if TYPE_CHECKING:
    import numpy as np

    from handlab.devices.base import Device
    from handlab.devices.clock import Clock

    from .schema.protocol import Protocol

__all__ = ["Prompter", "ModelStore", "Rig", "Recorder", "RecordingTap", "TrialContext",
           "TrialFailed", "EmergencyStopped"]

logger = logging.getLogger(__name__)


class TrialFailed(RuntimeError):
    """The trial could not be completed (no grasp, object dropped, timeout...)."""

    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


class EmergencyStopped(KeyboardInterrupt):
    """The experimenter stopped the trial (Ctrl-C or the console key); the actuators are
    already safe. The runner marks the attempt and asks what to do next."""

    def __init__(self, source: str) -> None:
        super().__init__(source)
        self.source = source


class Prompter(TypingProtocol):
    """Asks the experimenter; in simulated sessions the answer is automatic and logged."""

    def prompt(self, t_s: float, text: str, *, action: str | None = None,
               choices: tuple[str, ...] = ("ok",), **data: Any) -> str: ...


class ModelStore(TypingProtocol):
    """Where trained models are saved with the session and reloaded."""

    def load_model(self, subject: str, name: str) -> Any: ...

    def load_models(self, subject: str, prefix: str) -> list[Any]:
        """Every model of ``subject`` whose name starts with ``prefix``, oldest first."""


class Rig(TypingProtocol):
    """The session's devices by role."""

    devices: dict[str, Device]

    def sync(self, t_s: float) -> None:
        """Bring inputs up to ``t_s`` (simulated worlds advance; real devices do nothing)."""

    def safe_state(self) -> None:
        """Every actuator to its safe state."""


# rows[n] = row and rows[n:n+k] = block, compiled (models/_kernels.c); they refuse (TypeError,
# ValueError) what is not a plain row of numbers or a float64 block, which NumPy's assignment
# then takes
_put_row = _KERNELS.put_row if _KERNELS is not None else None
_put_block = _KERNELS.put_block if _KERNELS is not None else None
_REFUSED = (TypeError, ValueError, BufferError)

#: Rows a stream reserves before its first sample (2**20: 1 h at about 290 Hz); a longer or
#: faster stream grows, so a long trial at a high rate never asks for all its memory at once.
_PREALLOCATED_ROWS = 2**20


class RecordingTap(TypingProtocol):
    """Sees what a :class:`Recorder` records as it is recorded (the live view). Called on the
    control thread: each method must return at once (no copying, waiting or I/O)."""

    def stream_opened(self, buffer: _Buffer, name: str) -> None: ...

    def samples(self, buffer: _Buffer, start: int, stop: int) -> None:
        """Rows ``start:stop`` were appended to ``buffer`` (rows are never changed after)."""

    def event(self, t_s: float, kind: str, text: str, data: dict[str, Any] | None) -> None: ...


class _Buffer:
    __slots__ = ("data", "t", "n", "units", "channels", "rate_hz", "tap")

    def __init__(self, n_channels: int, units: str, channels: list[str], rate_hz: float | None,
                 dtype: type, capacity: int) -> None:
        import numpy as np

        self.data = np.empty((max(capacity, 16), n_channels), dtype=dtype)
        self.t = np.empty(max(capacity, 16))
        self.n = 0
        self.units = units
        self.channels = channels
        self.rate_hz = rate_hz
        self.tap: Any = None     # RecordingTap.samples, when a live view watches the stream

    def _grow(self, need: int) -> None:
        import numpy as np

        cap = max(need, 2 * len(self.t))
        data = np.empty((cap, self.data.shape[1]), dtype=self.data.dtype)
        data[: self.n] = self.data[: self.n]
        t = np.empty(cap)
        t[: self.n] = self.t[: self.n]
        self.data, self.t = data, t

    def append_block(self, t: np.ndarray, data: np.ndarray) -> None:
        k = len(t)
        if self.n + k > len(self.t):
            self._grow(self.n + k)
        stored = False
        if _put_block is not None:
            try:
                _put_block(self.data, self.t, self.n, t, data)
                stored = True
            except _REFUSED:
                pass   # NumPy's assignment converts what it can and names what it cannot
        if not stored:
            self.data[self.n:self.n + k] = data
            self.t[self.n:self.n + k] = t
        self.n += k
        if k and self.tap is not None:
            self.tap(self, self.n - k, self.n)

    def append_row(self, t: float, row: Any) -> None:
        if self.n >= len(self.t):
            self._grow(self.n + 1)
        stored = False
        if _put_row is not None:
            try:
                _put_row(self.data, self.t, self.n, t, row)
                stored = True
            except _REFUSED:
                pass
        if not stored:
            self.data[self.n] = row
            self.t[self.n] = t
        self.n += 1
        if self.tap is not None:
            self.tap(self, self.n - 1, self.n)


class Recorder:
    """Per-trial stream buffers, written to the store in the trial's transaction; ``view``
    (a :class:`RecordingTap`), when given, sees every stream, sample and event as it comes."""

    def __init__(self, view: RecordingTap | None = None) -> None:
        self._streams: dict[str, _Buffer] = {}
        self.events: list[tuple[float, str, str, dict[str, Any] | None]] = []
        self.view = view

    def stream(self, name: str, channels: list[str], units: str, rate_hz: float | None,
               *, dtype: type | None = None, expected_s: float = 60.0) -> _Buffer:
        """A new stream of ``len(channels)`` columns (``dtype``: float64 unless given), with room
        for ``expected_s`` of samples at ``rate_hz`` (at most ``_PREALLOCATED_ROWS`` rows are
        reserved up front; the buffer grows beyond)."""
        import numpy as np

        cap = min(int(expected_s * rate_hz) + 16, _PREALLOCATED_ROWS) if rate_hz else 256
        buf = _Buffer(len(channels), units, channels, rate_hz,
                      np.float64 if dtype is None else dtype, cap)
        self._streams[name] = buf
        if self.view is not None:
            self.view.stream_opened(buf, name)
            buf.tap = self.view.samples
        return buf

    def event(self, t_s: float, kind: str, text: str, data: dict[str, Any] | None = None) -> None:
        self.events.append((t_s, kind, text, data))
        if self.view is not None:
            self.view.event(t_s, kind, text, data)
        logger.debug("%.3f %s %s", t_s, kind, text)

    def streams(self) -> list[tuple[str, np.ndarray, np.ndarray, str, list[str], float | None]]:
        return [(name, b.data[: b.n], b.t[: b.n], b.units, b.channels, b.rate_hz)
                for name, b in self._streams.items()]


@dataclass
class TrialContext:
    """Everything a trial kind may use. Trial kinds never touch the store directly."""

    protocol: Protocol
    entry: PlanEntry
    rig: Rig
    clock: Clock
    prompter: Prompter
    models: ModelStore
    recorder: Recorder = field(default_factory=Recorder)
    saved_models: list[tuple[str, str, dict[str, Any], Any]] = field(default_factory=list)
    random_state: int = 0
    tick_times: list[float] | None = None   # when a list, the loop appends each tick's work (s)

    @property
    def control_rate_hz(self) -> float:
        return self.protocol.protocol.control_rate_hz

    def device(self, role: str) -> Any:
        return self.rig.devices[role]

    def signal_chain(self, role: str) -> Any:
        """A fresh streaming chain of the protocol's ``[signal.<role>]`` steps for that role."""
        from handlab.models.signal import chain_from_steps

        spec = self.protocol.roles[role]
        steps = [s.model_dump(exclude_none=True) for s in self.protocol.signal[role].steps]
        return chain_from_steps(steps, fs_hz=spec.rate_hz, n_channels=spec.channels)

    def emg_stream(self, role: str, expected_s: float) -> _Buffer:
        """The trial's ``emg`` stream for an EMG role (float32, its channel labels)."""
        spec = self.protocol.roles[role]
        labels = spec.channel_labels or [f"ch{i}" for i in range(spec.channels)]
        import numpy as np

        return self.recorder.stream("emg", labels, spec.units, spec.rate_hz, dtype=np.float32,
                                    expected_s=expected_s)

    def save_model(self, name: str, kind: str, params: dict[str, Any], obj: Any) -> None:
        self.saved_models.append((name, kind, params, obj))
