"""What a stored session says about its recordings: the protocol's roles with their recording
metadata, the session script's subjects, site and device bindings, read back from the exact
texts the store keeps with the session."""

from __future__ import annotations

import tomllib
from dataclasses import dataclass
from typing import Any

from handlab.analysis.errors import AnalysisError
from handlab.protocols.loader import parse_protocol, validate_model
from handlab.protocols.schema.metadata import UNIT_SCALE_TO_V, EmgRecording, SensorRecording
from handlab.sessions.schema import SessionScript

__all__ = ["StoredSession", "ChannelInfo", "read_session", "STORED_UNIT_NOTES"]

#: Stored units that are not physical units, and what they mean.
STORED_UNIT_NOTES = {
    "int8": "raw 8-bit counts of the amplifier",
    "normalised": "amplitude normalised by the device",
    "mixed": "several units (see each channel)",
    "code": "a numeric code",
}


@dataclass(frozen=True)
class ChannelInfo:
    """One exported channel: BIDS name, the stored label, type, unit and the factor that
    turns a stored value into ``units``."""

    name: str
    label: str
    type: str
    units: str
    scale: float
    description: str


@dataclass(frozen=True)
class StoredSession:
    """A session of the store with its protocol and session script parsed again."""

    row: dict[str, Any]
    protocol: Any
    script: SessionScript

    @property
    def name(self) -> str:
        return str(self.row["name"])

    @property
    def task_label(self) -> str:
        """The BIDS task label: the protocol id, letters and digits only."""
        from .labels import bids_label

        return bids_label("protocol id", self.protocol.protocol.id)

    def emg_roles(self) -> list[str]:
        return [r for r, spec in self.protocol.roles.items() if spec.kind == "emg"]

    def role_of_stream(self, stream: str) -> str | None:
        return stream if stream in self.protocol.roles else None

    def emg_recording(self, role: str) -> EmgRecording | None:
        return getattr(self.protocol.roles[role], "recording", None)

    def sensor_recording(self, stream: str) -> SensorRecording | None:
        """The recording metadata of the role that records ``stream`` (the role of that
        name, else the first non-EMG input role whose ``channel_units`` cover it)."""
        role = self.role_of_stream(stream)
        rec = getattr(self.protocol.roles[role], "recording", None) if role else None
        return rec if isinstance(rec, SensorRecording) else None

    def emg_channels(self, role: str, labels: list[str], stored_units: str) -> list[ChannelInfo]:
        """The channels of an EMG stream in physical units (``recording.units``, else uV for
        volts), with a name of at most 16 characters (the BDF label field)."""
        rec = self.emg_recording(role)
        if stored_units == "V":
            units = rec.units if rec is not None else "uV"
            scale = 1.0 / UNIT_SCALE_TO_V[units]
        elif rec is not None and rec.gain is not None:
            units, scale = rec.units, float(rec.gain)
        else:
            raise AnalysisError(
                f"session {self.name!r}: EMG role {role!r} stores {stored_units!r} values "
                f"({STORED_UNIT_NOTES.get(stored_units, 'not a physical unit')}) and its "
                f"protocol gives no gain to turn them into volts; add roles.{role}.recording "
                "with units and gain (see protocols/schema/metadata.py) before a BIDS export")
        muscles = rec.target_muscles if rec is not None and rec.target_muscles else None
        short = all(len(x) <= 16 and x.isprintable() and "\t" not in x for x in labels)
        out = []
        for i, label in enumerate(labels):
            name = label if short and len(set(labels)) == len(labels) else f"EMG{i}"
            muscle = muscles[i] if muscles else label
            desc = f"EMG channel {label!r} over {muscle}"
            if stored_units != "V":
                desc += (f"; stored as {stored_units} ({STORED_UNIT_NOTES.get(stored_units)}), "
                         f"exported as value x {scale:g} {units}"
                         + (f" ({rec.gain_source})" if rec is not None and rec.gain_source
                            else ""))
            out.append(ChannelInfo(name, label, "EMG", units, scale, desc))
        return out

    def sensor_channels(self, stream: str, labels: list[str], stored_units: str
                        ) -> list[ChannelInfo]:
        """The channels of a non-EMG stream: units from the role's ``recording``, else the
        stored units where they are physical, else ``n/a`` with the stored meaning."""
        rec = self.sensor_recording(stream)
        out = []
        for label in labels:
            units = rec.channel_units.get(label) if rec is not None else None
            ctype = (rec.channel_types.get(label) if rec is not None else None) or "MISC"
            desc = rec.channel_descriptions.get(label) if rec is not None else None
            if units is None:
                units = "n/a" if stored_units in STORED_UNIT_NOTES else stored_units
            if desc is None:
                note = STORED_UNIT_NOTES.get(stored_units)
                desc = f"{stream} channel {label!r}" + (
                    f" (stored units {stored_units!r}: {note})" if note else "")
            out.append(ChannelInfo(label, label, ctype, units, 1.0, desc))
        return out


def read_session(row: dict[str, Any]) -> StoredSession:
    """Parse the protocol and session texts stored with ``row`` (a ``StoreReader.sessions``
    row).

    Raises
    ------
    AnalysisError
        A stored text no longer validates (it was written by another handlab version).
    """
    where = f"session {row['name']!r}"
    try:
        proto = parse_protocol(tomllib.loads(row["protocol_text"]), row["protocol_text"],
                               f"<protocol stored with {where}>")
        script = validate_model(SessionScript, tomllib.loads(row["session_text"]),
                                f"<session script stored with {where}>")
    except (ValueError, tomllib.TOMLDecodeError) as exc:
        raise AnalysisError(f"{where}: its stored protocol or session script does not "
                            f"validate with this handlab ({exc}); export it with the handlab "
                            "version that ran it") from None
    return StoredSession(row, proto.model, script)
