"""ForkedCall: a function run in a forked child, its value, its error, its death."""

import os
import subprocess
import sys
import time

import pytest
import torch

from pi_pilco.forked import ForkedCall, can_fork

pytestmark = pytest.mark.skipif(not can_fork(), reason="needs os.fork")


def test_the_childs_value_comes_back_and_the_parent_is_untouched():
    x = torch.arange(4.0, dtype=torch.float64)

    def work():
        x.mul_(10.0)  # the child's copy only
        return {"pid": os.getpid(), "x": x.clone(), "threads": torch.get_num_threads()}

    value = ForkedCall(work).result()
    assert value["pid"] != os.getpid()
    assert torch.equal(value["x"], 10.0 * torch.arange(4.0, dtype=torch.float64))
    assert torch.equal(x, torch.arange(4.0, dtype=torch.float64))
    assert value["threads"] == torch.get_num_threads()


def test_an_exception_in_the_child_is_raised_with_its_traceback():
    def fail():
        raise KeyError("no such context variable 'g'")

    call = ForkedCall(fail)
    with pytest.raises(RuntimeError, match=r"(?s)raised:.*KeyError.*no such context"):
        call.result()
    with pytest.raises(RuntimeError, match="already taken"):
        call.result()


def test_a_child_that_dies_without_an_answer_is_named():
    with pytest.raises(RuntimeError, match=r"without an answer \(exit status 3\)"):
        ForkedCall(lambda: os._exit(3)).result()


def test_cancel_kills_a_running_child():
    call = ForkedCall(lambda: time.sleep(60))
    start = time.perf_counter()
    call.cancel()
    call.cancel()  # twice is harmless
    assert time.perf_counter() - start < 10


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux's")
def test_the_child_ends_with_a_killed_parent():
    """A training killed mid-optimisation leaves no forked optimisation behind."""
    script = (
        "import time\n"
        "from pi_pilco.forked import ForkedCall\n"
        "call = ForkedCall(lambda: time.sleep(60))\n"
        "print(call.pid, flush=True)\n"
        "time.sleep(60)\n"
    )
    parent = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    assert parent.stdout is not None
    child = int(parent.stdout.readline())
    parent.kill()
    parent.wait()
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline and _alive(child):
        time.sleep(0.05)
    assert not _alive(child)


def _alive(pid):
    # a zombie (killed, not yet reaped by init) counts as ended
    try:
        with open(f"/proc/{pid}/stat") as stat:
            return stat.read().split(")")[-1].split()[0] != "Z"
    except FileNotFoundError:
        return False
