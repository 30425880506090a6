"""``python -m gaitlib.study.kernel_watch <papermill arguments>``: papermill, saying which signal ended its kernel.

papermill reports a dead kernel only as ``DeadKernelError: Kernel died``. The signal that ended it (SIGKILL from
the out-of-memory killer, say) is known only to papermill's own process, which reaps the kernel; this prints it
into the job's log (``KERNEL_SIGNAL``), where the batch reads it to name the failure (``runner.failure_reason``).

It is the batch's job process: first of all it arms its own death with the batch (``die_with_parent``: SIGKILL
when the process that started it dies, and an exit at once if that one is gone already), so that a killed batch
leaves no job holding its lock.
"""

from __future__ import annotations

import signal
import sys

KERNEL_SIGNAL = "# gaitlib.batch: the kernel was killed by "  # followed by the signal's name, e.g. SIGKILL


def _report_kernel_signal() -> None:
    """Wrap jupyter_client's local provisioner's ``poll`` so that the first negative return code is printed."""
    from jupyter_client.provisioning.local_provisioner import LocalProvisioner

    poll = LocalProvisioner.poll

    async def reporting_poll(self) -> int | None:
        code = await poll(self)
        if code is not None and code < 0 and not getattr(self, "_gaitlib_reported", False):
            self._gaitlib_reported = True
            try:
                name = signal.Signals(-code).name
            except ValueError:
                name = f"signal {-code}"
            print(f"\n{KERNEL_SIGNAL}{name} (PID {getattr(self, 'pid', '?')})", file=sys.stderr, flush=True)
        return code

    LocalProvisioner.poll = reporting_poll


def main() -> None:
    from gaitlib.common.processes import die_with_parent

    die_with_parent()  # the PID its starter named (runner.start_child, cluster.run_job), before anything else
    _report_kernel_signal()
    from papermill.cli import papermill

    papermill()


if __name__ == "__main__":
    main()
