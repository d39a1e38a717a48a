"""Start the ROS 1 bridge under a Python where both rospy and zenoh import.

In the project's ``.venv`` rospy is missing: make (or reuse) ``.venv-ros`` and re-execute the node
there, the parsed options travelling in ``RLNAV_BRIDGE_ARGS`` (JSON), so they are parsed once.
"""

from __future__ import annotations

import importlib.util
import json
import os
import sys

from services.bridges import rosenv


def args_to_json(args) -> str:
    return json.dumps({k: v for k, v in vars(args).items() if not k.startswith("_") and not callable(v)})


def run(args) -> int:
    if args.namespace:   # the node's own namespace, read by rospy when it is imported (as ROS_NAMESPACE=bot1 rosrun)
        os.environ["ROS_NAMESPACE"] = "/" + args.namespace
    if importlib.util.find_spec("rospy") is not None:  # already where it imports: run here
        from services.bridges.ros1 import node
        return node.run(args)
    try:
        python = rosenv.ensure()
    except RuntimeError as e:
        print(f"rlnav bridge ros1: {e}", file=sys.stderr)
        return 2
    env = {**os.environ, rosenv.ARGS_ENV: args_to_json(args)}
    sys.stdout.flush()
    sys.stderr.flush()
    os.execve(str(python), [str(python), "-m", "services.bridges.ros1.node"], env)
    return 0  # not reached
