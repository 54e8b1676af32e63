#!/usr/bin/env python3
"""Decodes every message of FALCON recordings with the ROS 2 readers of the `mcap` PyPI packages.

Nothing of FALCON is imported: each channel is decoded from the `ros2msg` schema text stored in the file, the
way Foxglove and rosbag2 do. Prints one row per channel (topic, schema, messages, a sample field) and exits
non-zero if any message fails to decode.

    python3 -m venv .venv && .venv/bin/pip install mcap mcap-ros2-support
    .venv/bin/python scripts/check_mcap_ros2.py demos/t2/*.mcap
"""

import sys
from collections import defaultdict

from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory


def sample(msg):
    """A short, human-readable field of a decoded message."""
    for field in ("encoding", "progress", "gripper", "vx", "kind", "step", "sim_time_ns"):
        if hasattr(msg, field):
            value = getattr(msg, field)
            if field == "encoding":
                return f"{msg.width}x{msg.height} {value}, {len(msg.data)} bytes"
            return f"{field}={value}"
    return ""


def check(path):
    counts = defaultdict(int)
    schemas = {}
    samples = {}
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        header = reader.get_header()
        for schema, channel, message, decoded in reader.iter_decoded_messages():
            counts[channel.topic] += 1
            schemas[channel.topic] = f"{schema.name} ({schema.encoding}/{channel.message_encoding})"
            samples.setdefault(channel.topic, sample(decoded))
    print(f"{path}: profile {header.profile!r}, {sum(counts.values())} messages")
    for topic in sorted(counts):
        print(f"  {topic:40} {schemas[topic]:55} {counts[topic]:6}  {samples[topic]}")
    return sum(counts.values())


def main(paths):
    if not paths:
        print(__doc__)
        return 2
    failed = 0
    for path in paths:
        try:
            if check(path) == 0:
                print(f"{path}: no messages")
                failed += 1
        except Exception as e:  # noqa: BLE001 - report and go on with the next file
            print(f"{path}: FAILED: {e}")
            failed += 1
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
