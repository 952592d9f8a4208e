#!/usr/bin/env python3
"""Opens a dmcm recording with the official Python `mcap` reader and decodes every message
of every channel: `json` channels with the standard library against their `jsonschema`
(no msgpack involved), `msgpack` channels with the `msgpack` package (the envelope, then
its body). Prints one line per channel and exits non-zero if anything fails to decode.

    python3 -m venv /tmp/v && /tmp/v/bin/pip install mcap msgpack jsonschema
    /tmp/v/bin/python scripts/check-mcap.py RECORDING.mcap
"""
import json
import sys
from collections import defaultdict

import jsonschema
import msgpack
from mcap.reader import make_reader


def main(path):
    counts = defaultdict(lambda: [0, 0])  # topic -> [decoded, failed]
    info = {}
    validators = {}
    with open(path, "rb") as f:
        reader = make_reader(f)
        for schema, channel, message in reader.iter_messages():
            key = channel.topic
            info[key] = (channel.message_encoding, schema.name if schema else "", schema.encoding if schema else "")
            try:
                if channel.message_encoding == "json":
                    value = json.loads(message.data)
                    if schema.id not in validators:
                        validators[schema.id] = jsonschema.Draft7Validator(json.loads(schema.data))
                    validators[schema.id].validate(value)
                elif channel.message_encoding == "msgpack":
                    envelope = msgpack.unpackb(message.data, raw=False)
                    body = envelope["body"]
                    msgpack.unpackb(body, raw=False, strict_map_key=False)
                else:
                    raise ValueError(f"unknown message encoding {channel.message_encoding}")
                counts[key][0] += 1
            except Exception as e:  # report and go on: every channel gets its line
                counts[key][1] += 1
                if counts[key][1] == 1:
                    print(f"FAILED {key}: {e}", file=sys.stderr)
    failed = 0
    print(f"{'channel':<62} {'encoding':<8} {'schema':<22} {'decoded':>8} {'failed':>6}")
    for key in sorted(counts):
        ok, bad = counts[key]
        enc, name, _ = info[key]
        failed += bad
        print(f"{key:<62} {enc:<8} {name:<22} {ok:>8} {bad:>6}")
    json_channels = sum(1 for k in counts if info[k][0] == "json")
    print(f"{len(counts)} channels ({json_channels} json), {sum(c[0] for c in counts.values())} messages decoded, {failed} failed")
    return 1 if failed or not counts else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1]))
