"""``rlnav export --onnx``: a DQN model file as an ONNX model (rlnav/agent/onnx_model.py says what it
holds), for runtimes other than rlnav's; the planner loads it too (``rlnav planner --model F.onnx``)."""

from __future__ import annotations

import sys


def add_arguments(p) -> None:
    p.add_argument("--onnx", action="store_true", help="write an ONNX model (the one format there is)")
    p.add_argument("--model", default=None, help="the DQN model file (default models/dqn_default.rlnav)")
    p.add_argument("--out", required=True, help="the file to write, e.g. dqn.onnx")


def run(args) -> int:
    from rlnav.agent.model import ModelError
    from rlnav.agent.onnx_model import INPUT, OUTPUT, to_onnx
    from rlnav.agent.policy import read_model
    from rlnav.control.learned import MODELS_DIR
    from rlnav.runtime import atomic_write

    if not args.onnx:
        print("rlnav export: name the format: --onnx", file=sys.stderr)
        return 2
    src = args.model or MODELS_DIR / "dqn_default.rlnav"
    try:
        model = read_model(src)
        data = to_onnx(model)
    except ModelError as e:
        msg = str(e)
        print(f"rlnav export: {msg if msg.startswith(str(src)) else f'{src}: {msg}'}", file=sys.stderr)
        return 2
    try:
        atomic_write(args.out, data)
    except OSError as e:
        print(f"rlnav export: cannot write {args.out}: {e.strerror or e}", file=sys.stderr)
        return 2
    print(f"rlnav export: wrote {args.out} ({len(data)} bytes): input {INPUT!r} [batch, {model.encoding.dim}] "
          f"(the encoded state times its input_scale), output {OUTPUT!r} [batch, {len(model.actions)}] Q-values")
    return 0
