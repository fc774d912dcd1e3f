"""``python -m pipelines.benchmark``: ``pmatch-sfm benchmark`` (:mod:`pmatch_sfm.benchmarks`), same options.

    python -m pipelines.benchmark --quick                      # every suite, every method, < 10 min
    python -m pipelines.benchmark --suites real pose --methods pmatch sift aliked-lightglue
"""

import sys

from pmatch_sfm.cli import main

if __name__ == "__main__":
    sys.exit(main(["benchmark", *sys.argv[1:]]))
