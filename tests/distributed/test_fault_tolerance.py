"""A worker process killed (SIGKILL) while it runs a session's pipeline loses no session:
the scheduler reruns its tasks elsewhere and the batch ends with the same results, bit
for bit, as the eager run."""

from __future__ import annotations

import os
import signal
import threading
import time

from freecap_graph.distributed.batch import plan_jobs, run_batch

from .conftest import assert_same_results


def _executing(dask_worker) -> list[str]:
    return [str(ts.key) for ts in dask_worker.state.executing]


def _transitions(dask_scheduler, key: str) -> list[tuple[str, str, str]]:
    """(start, finish, stimulus) of every scheduler transition of ``key``."""
    return [(t[1], t[2], t[4]) for t in dask_scheduler.transition_log if str(t[0]) == key]


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # a zombie still answers signal 0: look at its state
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(")")[-1].split()[0] != "Z"
    except FileNotFoundError:
        return False


def test_killed_worker_loses_no_session(client, session_dirs, fast_params, eager_results,
                                        tmp_path):
    pids = client.run(os.getpid)  # worker address -> pid
    killed: dict = {}

    def kill_one_mid_task() -> None:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and not killed:
            for addr, keys in client.run(_executing).items():
                running = [k for k in keys if k.startswith("run-")]
                if running and addr in pids:
                    os.kill(pids[addr], signal.SIGKILL)
                    killed.update(addr=addr, pid=pids[addr], key=running[0])
                    return
            time.sleep(0.05)

    killer = threading.Thread(target=kill_one_mid_task, daemon=True)
    killer.start()
    jobs = plan_jobs(session_dirs, tmp_path)
    report = run_batch(client, jobs, "offline", fast_params, retries=1)
    killer.join(timeout=5)

    assert killed, "no worker was seen running a pipeline task"
    assert not _alive(killed["pid"])
    assert killed["addr"] not in client.scheduler_info()["workers"]
    # the killed task was in progress there, was taken back when the worker was lost,
    # and then finished elsewhere
    log = client.run_on_scheduler(_transitions, key=killed["key"])
    lost = [i for i, (a, b, why) in enumerate(log)
            if (a, b) == ("processing", "released") and why.startswith("handle-worker-cleanup")]
    assert lost, log
    assert ("processing", "memory") in [(a, b) for a, b, _ in log[lost[0]:]], log
    assert [o.status for o in report.outcomes] == ["done"] * len(jobs), report.outcomes
    for job in jobs:
        assert_same_results(job.result_dir, eager_results[job.name])
    # the nanny brings the worker back, so the shared cluster has two workers again
    client.wait_for_workers(2, timeout=60)
