"""``rlnav worlds``: write the worlds of a family for a range of seeds as scenario files.

    rlnav worlds --family barn_unmapped --seeds 20000:20100 --split test --out worlds/test

Every world is made and checked before the first file is written, so bad options write nothing.
"""

from __future__ import annotations

import math
import sys
from collections import Counter
from pathlib import Path

import yaml

from rlnav.runtime import atomic_write
from rlnav.worlds.families import FAMILIES
from rlnav.worlds.make import SPLITS, TEST_ONLY, WorldError, get_family, make_world


def add_arguments(p) -> None:
    p.add_argument("--family", required=True, help=f"one of: {', '.join(FAMILIES)}")
    p.add_argument("--seeds", required=True, help="A:B for seeds A to B - 1, or one seed A")
    p.add_argument("--out", required=True, type=Path, help="folder for the files (NAME.yaml each)")
    p.add_argument("--split", choices=tuple(SPLITS),
                   help="refuse seeds or a family outside this split (docs/worlds.md)")
    p.add_argument("--size", help="the layout's size in m (default: the family's)")
    p.add_argument("--boxes", type=int, help="unmapped boxes per world (default: the family's draw)")
    p.add_argument("--posts", type=int, help="unmapped posts per world (default: the family's draw)")
    p.add_argument("--walkers", type=int, help="walkers per world (default: the family's draw)")
    p.add_argument("--runs", type=int, default=2, help="runs per world in its file (default 2)")


def parse_seeds(text: str) -> range:
    lo, sep, hi = text.partition(":")
    try:
        a, b = int(lo), (int(hi) if sep else int(lo) + 1)
    except ValueError:
        raise WorldError(f"--seeds {text!r}: seeds are integers, written A:B (A to B - 1) or A") from None
    if a < 0 or b <= a:
        raise WorldError(f"--seeds {text!r}: needs 0 <= A < B")
    return range(a, b)


def _options(args) -> dict:
    opts = {}
    if args.size is not None:
        try:
            opts["size"] = float(args.size)
        except ValueError:
            raise WorldError(f"--size {args.size!r}: expected a length in m") from None
        if not math.isfinite(opts["size"]) or opts["size"] <= 0:
            raise WorldError(f"--size {args.size!r}: expected a length in m, > 0")
    for k in ("boxes", "posts", "walkers"):
        v = getattr(args, k)
        if v is not None and v < 0:
            raise WorldError(f"--{k} {v}: expected 0 or more")
        opts[k] = v
    if args.runs < 1:
        raise WorldError(f"--runs {args.runs}: expected 1 or more")
    return opts


def run(args) -> int:
    try:
        get_family(args.family)
        seeds = parse_seeds(args.seeds)
        opts = _options(args)
        if args.out.exists() and not args.out.is_dir():
            raise WorldError(f"--out {args.out}: not a folder")
        if args.split:
            lo, hi = SPLITS[args.split]
            if args.family in TEST_ONLY and args.split != "test":
                raise WorldError(f"{args.family} is held out for the test split: it has no {args.split} worlds")
            if seeds.start < lo or seeds.stop > hi:
                raise WorldError(f"seeds {args.seeds} are not all in the {args.split} split ({lo}:{hi})")
        worlds, rejected = [], Counter()
        for seed in seeds:
            text, r = make_world(args.family, seed, runs=args.runs, **opts)
            worlds.append(text)
            rejected += r
    except WorldError as e:
        print(f"rlnav worlds: {e}", file=sys.stderr)
        return 2
    bodies = []
    for text in worlds:
        data = yaml.safe_load(text)
        bodies.append(len(data["world"]["walls"]) + len(data["obstacles"]))
        atomic_write(args.out / f"{data['name']}.yaml", text)
    why = "; ".join(f"{n} {reason}" for reason, n in sorted(rejected.items())) or "none"
    print(f"rlnav worlds: wrote {len(worlds)} {args.family} worlds (seeds {seeds.start}:{seeds.stop}) to {args.out}; "
          f"bodies per world {min(bodies)} to {max(bodies)} (mean {sum(bodies) / len(bodies):.1f}); "
          f"rejected draws: {sum(rejected.values())} ({why})")
    return 0
