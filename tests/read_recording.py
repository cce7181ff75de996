#!/usr/bin/env python3
"""Reads a Locus MCAP recording with the Python `mcap` package and prints a JSON summary.

Independent of the Rust side: the messages are decoded by `mcap-protobuf-support` from the
FileDescriptorSet embedded in each channel's schema, as Foxglove does.

Usage: python3 tests/read_recording.py FILE.mcap
Prints {"profile", "metadata": {name: {k: v}}, "channels": {topic: {"schema",
"schema_encoding", "message_encoding", "count"}}, "statistics_counts": {topic: n},
"frames": {topic: [sequence, ...]}, "estimates": {topic: [[sequence, x, y, theta], ...]} (pose numbers as the integers of
their IEEE-754 bits, so they compare exactly),
"fields": [field_id, ...], "registered": [[field_id, robot_id], ...], "worlds": {topic: n},
"world_states": {topic: [[log_time, [[robot_id, x, y, theta], ...], [x, y] or null], ...]},
"scenes": {topic: [[log_time, [deletion type, ...], [[entity_id, frame_id, x, y, theta], ...]], ...]}
(an entity's place is its first arrow's, else its first sphere's),
"poses": {topic: [[frame_id, x, y, theta], ...]}}; x and y as bits, theta (from the
quaternion of a Foxglove pose) as a number.
"""

import json
import math
import struct
import sys

from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory


def bits(x: float) -> int:
    """The IEEE-754 bits of a double: JSON numbers would not round-trip exactly."""
    return struct.unpack("<Q", struct.pack("<d", x))[0]


def heading(q) -> float:
    """The rotation about z of a quaternion that turns only about z."""
    return 2.0 * math.atan2(q.z, q.w)


def place(pose) -> list:
    return [bits(pose.position.x), bits(pose.position.y), heading(pose.orientation)]


def main(path: str) -> None:
    out = {
        "channels": {},
        "frames": {},
        "estimates": {},
        "fields": [],
        "registered": [],
        "worlds": {},
        "world_states": {},
        "scenes": {},
        "poses": {},
    }
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        out["profile"] = reader.get_header().profile
        out["metadata"] = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        summary = reader.get_summary()
        topics = {cid: ch.topic for cid, ch in summary.channels.items()}
        out["statistics_counts"] = {
            topics[cid]: n for cid, n in summary.statistics.channel_message_counts.items()
        }
        for schema, channel, message, decoded in reader.iter_decoded_messages(
            log_time_order=False
        ):
            entry = out["channels"].setdefault(
                channel.topic,
                {
                    "schema": schema.name,
                    "schema_encoding": schema.encoding,
                    "message_encoding": channel.message_encoding,
                    "count": 0,
                },
            )
            entry["count"] += 1
            if schema.name == "locus.v1.Frame":
                out["frames"].setdefault(channel.topic, []).append(decoded.sequence)
            elif schema.name == "locus.v1.Estimate":
                p = decoded.pose.pose
                out["estimates"].setdefault(channel.topic, []).append(
                    [decoded.sequence, bits(p.x), bits(p.y), bits(p.theta)]
                )
            elif schema.name == "locus.v1.CreateFieldRequest":
                out["fields"].append(decoded.field_id)
            elif schema.name == "locus.v1.RegisterRobotRequest":
                out["registered"].append([decoded.field_id, decoded.robot_id])
            elif schema.name == "locus.v1.World":
                out["worlds"][channel.topic] = out["worlds"].get(channel.topic, 0) + 1
                robots = [
                    [r.robot_id, bits(r.pose.pose.x), bits(r.pose.pose.y), r.pose.pose.theta]
                    for r in decoded.robots
                    if r.HasField("pose")
                ]
                b = decoded.ball
                ball = [bits(b.position.x), bits(b.position.y)] if b.available else None
                out["world_states"].setdefault(channel.topic, []).append(
                    [message.log_time, robots, ball]
                )
            elif schema.name == "foxglove.SceneUpdate":
                entities = []
                for e in decoded.entities:
                    shape = e.arrows[0] if e.arrows else e.spheres[0]
                    entities.append([e.id, e.frame_id] + place(shape.pose))
                out["scenes"].setdefault(channel.topic, []).append(
                    [message.log_time, [d.type for d in decoded.deletions], entities]
                )
            elif schema.name == "foxglove.PoseInFrame":
                out["poses"].setdefault(channel.topic, []).append(
                    [decoded.frame_id] + place(decoded.pose)
                )
    json.dump(out, sys.stdout)


if __name__ == "__main__":
    main(sys.argv[1])
