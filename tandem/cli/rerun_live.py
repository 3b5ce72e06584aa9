"""`tandem run --rerun OUT.rrd`: the run streamed into a Rerun recording as it happens."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from logs.rerun_export import RerunSink, live
from messages.codec import MessageError, from_dict
from messages.keys import CellKeys
from messages.registry import MESSAGE_TYPES
from messages.scenario import Scenario


class RerunTap:
    """Decodes every message of the cell and hands it to a live `RerunSink`."""

    def __init__(self, path: Path, scenario: Scenario) -> None:
        self.path = path
        self.sink: RerunSink = live(path, scenario)

    def attach(self, bus: Any, keys: CellKeys) -> None:
        """Subscribe to everything of the cell (`bus` is a `tandem.bus.session.Bus`)."""
        bus.subscribe_raw(keys.all, self._on_sample)

    def _on_sample(self, sample: Any) -> None:
        try:
            raw = json.loads(sample.payload.to_bytes())
            cls = MESSAGE_TYPES.get(raw.get("type", "")) if isinstance(raw, dict) else None
            if cls is not None:
                self.sink.on_message(from_dict(cls, raw))
        except (ValueError, MessageError, RecursionError, KeyError, TypeError):
            return  # the recorder counts what is malformed; the viewer just skips it

    def close(self) -> None:
        """Finish the recording."""
        self.sink.close()
