"""``python -m gaitlib.report --results docs/results_quick.md --readme README.md [--batch-record outputs/batch.json]``:
copy a results summary into the README between its markers, its timing section first refreshed from the batch
record, and a whole study's time into the README's study-time markers (`make study` calls it)."""

import argparse

from gaitlib.report.results import include_results, refresh_timing

if __name__ == "__main__":
    parser = argparse.ArgumentParser(prog="python -m gaitlib.report",
                                     description="Refresh a results summary's timing section from a batch record "
                                                 "and copy the summary into the README between its markers.")
    parser.add_argument("--results", required=True, help="e.g. docs/results_quick.md")
    parser.add_argument("--readme", default=None, help="the README to copy the summary into (e.g. README.md)")
    parser.add_argument("--batch-record", default=None,
                        help="a batch.json whose times replace the summary's timing section first")
    arguments = parser.parse_args()
    if arguments.batch_record:
        print(f"wrote {refresh_timing(arguments.results, arguments.batch_record)}")
    if arguments.readme:
        print(f"wrote {include_results(arguments.readme, arguments.results, arguments.batch_record)}")
