"""Re-run the thesis's simulation study (chapters 6 and 7) and report, finding by finding,
whether we agree with it.

    python scripts/reproduce_thesis.py --out out/thesis [--workers 2] [--quick] [--docs docs]

Writes DIR/report.md, one PNG per study, and DIR/cases/*.json (every case's metrics).
"""

import argparse

from cosim.run.batch import default_workers
from cosim.thesis.report import reproduce


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="out/thesis")
    ap.add_argument("--workers", type=int, default=default_workers())
    ap.add_argument("--quick", action="store_true", help="few runs per case: a smoke test")
    ap.add_argument("--docs", metavar="DIR", help="also write DIR/thesis-reproduction.md and "
                    "its headline figures (the committed copy: --docs docs)")
    args = ap.parse_args(argv)
    reproduce(args.out, workers=args.workers, quick_mode=args.quick, docs_dir=args.docs)


if __name__ == "__main__":
    main()
