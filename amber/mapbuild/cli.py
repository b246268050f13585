"""``amber map build --world W --out maps/NAME.yaml``: build a map from simulated lidar."""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from amber.common.errors import AmberError
from amber.common.occupancy import save_map
from amber.common.world import load_world
from amber.mapbuild.oracle import MappingParams, build_map, simulated_scanner


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; returns the exit code (0 ok, 2 bad input)."""
    parser = argparse.ArgumentParser(prog="amber map", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    build = sub.add_parser("build", help="survey a world in the sim and save a map_server map")
    build.add_argument("--world", required=True, help="world file (worlds/*.toml)")
    build.add_argument("--out", required=True, help="output YAML path; the image goes beside it")
    build.add_argument("--resolution", type=float, default=0.05, help="cell size, m (default 0.05)")
    build.add_argument("--spacing", type=float, default=0.5, help="sweep lattice spacing, m")
    build.add_argument("--format", choices=["pgm", "png"], default="pgm", help="image format")
    build.add_argument("--seed", type=int, default=0, help="sim noise seed")
    args = parser.parse_args(list(argv) if argv is not None else None)
    try:
        world = load_world(args.world)
        params = MappingParams(resolution=args.resolution, spacing=args.spacing)
        began = time.perf_counter()
        grid, poses = build_map(world, simulated_scanner(world, seed=args.seed), params)
        image = save_map(grid, Path(args.out), image_format=args.format)
    except AmberError as exc:
        print(f"amber map build: {exc.code}: {exc.message}", file=sys.stderr)
        return 2
    free, occupied, unknown = grid.counts()
    print(
        f"{args.out}: {grid.width}x{grid.height} cells at {grid.resolution} m, "
        f"{free} free / {occupied} occupied / {unknown} unknown, {poses} sweep poses, "
        f"{time.perf_counter() - began:.1f} s; image {image.name}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
