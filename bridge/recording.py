"""MCAP recording of a run (`p2dbm run --record FILE.mcap`) and reading it back (`p2dbm replay`).

One channel per message kind, each with its schema name:
  /scene   schema "scene/1",  message encoding msgpack (the exact bytes a planner receives)
  /target  schema "target/1", message encoding msgpack
  /outcome schema "outcome",  message encoding json (once, at the end)
Timestamps: log_time = wall clock when recorded (ns since the epoch, the Foxglove timeline);
publish_time = simulated time of the scene (t_s, in ns). Metadata "run": run_id, scenario,
seed and the episode config (JSON).
"""
from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path
from typing import Any, Iterator

from planner_service import wire

SCENE_TOPIC, TARGET_TOPIC, OUTCOME_TOPIC = "/scene", "/target", "/outcome"


def _json_schema(cls: type, schema: str) -> bytes:
    """A JSON Schema describing a wire dataclass (for viewers; decoding uses planner_service.wire)."""
    props = {f.name: {"description": str(f.type)} for f in dataclasses.fields(cls)}
    doc = {"title": schema, "description": (cls.__doc__ or "").strip(), "type": "object",
           "properties": {"schema": {"const": schema}, **props},
           "columns": {block: list(cols) for block, (cols, _) in wire.BLOCKS.items()} if cls is wire.Scene else {}}
    return json.dumps(doc).encode()


class McapRecorder:
    """Episode hook writing scenes and targets to an MCAP file (closed on on_end)."""

    def __init__(self, path: str | Path):
        from mcap.writer import Writer  # lazy: mcap (the sim extra), only for --record

        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = open(self.path, "wb")
        self._writer = Writer(self._file)
        self._writer.start(profile="", library="p2dbm-sumo")
        self._channels: dict[str, int] = {}
        for topic, cls, schema in ((SCENE_TOPIC, wire.Scene, wire.SCENE_SCHEMA),
                                   (TARGET_TOPIC, wire.Target, wire.TARGET_SCHEMA)):
            sid = self._writer.register_schema(schema, "jsonschema", _json_schema(cls, schema))
            self._channels[topic] = self._writer.register_channel(topic, "msgpack", sid)
        sid = self._writer.register_schema("outcome", "jsonschema", b'{"title": "outcome", "type": "object"}')
        self._channels[OUTCOME_TOPIC] = self._writer.register_channel(OUTCOME_TOPIC, "json", sid)
        self._seq = 0
        self._t_ns = 0

    def _write(self, topic: str, data: bytes) -> None:
        self._writer.add_message(self._channels[topic], log_time=time.time_ns(), data=data,
                                 publish_time=self._t_ns, sequence=self._seq)

    def on_start(self, run_id: str, scenario: str, seed: int, config: dict) -> None:
        self._writer.add_metadata("run", {"run_id": run_id, "scenario": scenario, "seed": str(seed),
                                          "config": json.dumps(config, default=str)})

    def on_scene(self, scene: wire.Scene) -> None:
        self._seq, self._t_ns = scene.seq, int(round(scene.t_s * 1e9))
        self._write(SCENE_TOPIC, wire.encode_scene(scene))

    def on_target(self, scene: wire.Scene, target: wire.Target) -> None:
        self._write(TARGET_TOPIC, wire.encode_target(target))

    def on_end(self, result: dict) -> None:
        if self._file.closed:
            return
        self._write(OUTCOME_TOPIC, json.dumps(result, default=str).encode())
        self._writer.finish()
        self._file.close()


def read_recording(path: str | Path) -> Iterator[tuple[str, Any]]:
    """("scene", Scene) / ("target", Target) / ("outcome", dict) in recorded order."""
    from mcap.reader import make_reader  # lazy: mcap (the sim extra), only to read a recording

    with open(path, "rb") as f:
        for _, channel, message in make_reader(f).iter_messages(log_time_order=False):
            if channel.topic == SCENE_TOPIC:
                yield "scene", wire.decode_scene(message.data)
            elif channel.topic == TARGET_TOPIC:
                yield "target", wire.decode_target(message.data)
            elif channel.topic == OUTCOME_TOPIC:
                yield "outcome", json.loads(message.data)
