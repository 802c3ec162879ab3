"""Draw the study's data sets and trajectories (like its Figures 19-21) into PNG files.

Usage: python scripts/plot_datasets.py [--out DIR]   (same as ``torchik figures --out DIR``)
"""

import argparse

from torchik.data import plot_datasets


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="results/figures", help="output folder (default results/figures)")
    for path in plot_datasets(parser.parse_args().out):
        print(path)


if __name__ == "__main__":
    main()
