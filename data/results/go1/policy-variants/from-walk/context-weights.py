#!/usr/bin/env python3
"""How much the context policies' first layer weighs their context inputs: mean |w| of
actor.l0.weight over the 40 context columns against the 49 base-observation columns.
The context columns started at zero (init_policy). Reads the checkpoints' safetensors
blob directly (no torch needed). The checkpoints are read from the folder given, or from
this script's own.
  python3 data/results/go1/policy-variants/from-walk/context-weights.py > .../context-weights.txt
  python3 data/results/go1/policy-variants/from-walk/context-weights.py data/results/go1/policy-variants/from-height-walk"""
import json, os, struct, sys

HERE = sys.argv[1] if len(sys.argv) > 1 else os.path.dirname(os.path.abspath(__file__))
BASE_OBS = 49


def first_layer(path):
    b = open(path, "rb").read()
    j = b.find(b"safetensors") + len("safetensors")
    assert b[j] == 0xC6, "msgpack bin32 expected after the safetensors key"
    n = struct.unpack(">I", b[j + 1 : j + 5])[0]
    blob = b[j + 5 : j + 5 + n]
    hl = struct.unpack("<Q", blob[:8])[0]
    meta = json.loads(blob[8 : 8 + hl])["actor.l0.weight"]
    s, e = meta["data_offsets"]
    rows, cols = meta["shape"]
    return rows, cols, struct.unpack(f"<{rows * cols}f", blob[8 + hl + s : 8 + hl + e])


print("checkpoint      mean|w| base  mean|w| contexts  ratio")
for name in ["dmcm-best", "dmcm-500", "cavia-best", "cavia-500"]:
    rows, cols, w = first_layer(os.path.join(HERE, f"{name}.ckpt"))
    base = [abs(w[r * cols + c]) for r in range(rows) for c in range(BASE_OBS)]
    ctx = [abs(w[r * cols + c]) for r in range(rows) for c in range(BASE_OBS, cols)]
    mb, mc = sum(base) / len(base), sum(ctx) / len(ctx)
    print(f"{name:<15} {mb:>12.4f} {mc:>17.5f} {mc / mb:>6.3f}")
