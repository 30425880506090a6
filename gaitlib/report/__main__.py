"""``python -m gaitlib.report --results docs/results_quick.md --readme README.md``: copy a results summary
into the README between its markers (`make study` calls it)."""

import argparse

from gaitlib.report.results import include_results

if __name__ == "__main__":
    parser = argparse.ArgumentParser(prog="python -m gaitlib.report",
                                     description="Copy a results summary into the README between its markers.")
    parser.add_argument("--results", required=True, help="e.g. docs/results_quick.md")
    parser.add_argument("--readme", default="README.md")
    arguments = parser.parse_args()
    print(f"wrote {include_results(arguments.readme, arguments.results)}")
