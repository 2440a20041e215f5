"""Stop requests (Ctrl-C, SIGTERM): an interrupt that is remembered, raised again where Python dropped
it, and held back from a checkpoint's write and a data loader worker's birth."""

from __future__ import annotations

import os
import signal

import pytest

from recon.core.engine.train import Interrupted, start
from recon.core.run.files import write_atomically
from recon.core.run.stops import raise_if_stopped, stops_as_interrupts, stops_deferred

from support import tiny_spec


class _StopsInItsFinaliser:
    """A stop that lands in a finaliser, as one does where a data loader's workers end."""

    def __del__(self):
        signal.raise_signal(signal.SIGTERM)  # its interrupt is raised here and dropped by Python


@pytest.mark.parametrize("stop", [signal.SIGINT, signal.SIGTERM])
def test_a_stop_signal_raises_an_interrupt_and_is_remembered(stop, ctrl_c_reaches_the_process):
    before = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    with stops_as_interrupts() as request:
        with pytest.raises(KeyboardInterrupt):
            signal.raise_signal(stop)
    assert request.signal == stop and request.terminated == (stop == signal.SIGTERM)
    assert {s: signal.getsignal(s) for s in before} == before


def test_a_stop_signal_the_process_ignored_stays_ignored():
    previous = signal.signal(signal.SIGTERM, signal.SIG_IGN)
    try:
        with stops_as_interrupts() as request:
            signal.raise_signal(signal.SIGTERM)
        assert request.signal is None
    finally:
        signal.signal(signal.SIGTERM, previous)


@pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")  # the dropped interrupt
def test_a_stop_whose_interrupt_a_finaliser_dropped_is_raised_at_the_next_check():
    with stops_as_interrupts() as request:
        dropped = _StopsInItsFinaliser()
        del dropped  # no exception comes out of this
        assert request.terminated
        with pytest.raises(KeyboardInterrupt):
            raise_if_stopped()
    raise_if_stopped()  # no command runs: nothing to raise


@pytest.mark.parametrize("raise_after", [True, False])
def test_a_stop_inside_a_deferred_block_waits_for_its_end(raise_after):
    done = []
    with stops_as_interrupts():
        try:
            with stops_deferred(raise_after=raise_after):
                signal.raise_signal(signal.SIGTERM)
                done.append("the rest of the block")
            raised = False
        except KeyboardInterrupt:
            raised = True
        assert done == ["the rest of the block"] and raised == raise_after
        with pytest.raises(KeyboardInterrupt):  # left to the next check when not raised at the end
            raise_if_stopped()


def test_a_stop_inside_a_failing_deferred_block_is_left_to_the_next_check():
    with stops_as_interrupts():
        with pytest.raises(OSError, match="disk full"):
            with stops_deferred():
                signal.raise_signal(signal.SIGTERM)
                raise OSError("disk full")
        with stops_deferred():  # a later write (the interrupted run's last.pt) is not cut by it
            pass
        with pytest.raises(KeyboardInterrupt):
            raise_if_stopped()


def test_a_stop_during_a_file_write_lets_the_whole_file_land(tmp_path):
    path = tmp_path / "last.pt"

    def write(f):
        f.write(b"a" * 1000)
        signal.raise_signal(signal.SIGTERM)
        f.write(b"b" * 1000)

    with stops_as_interrupts():
        with pytest.raises(KeyboardInterrupt):
            write_atomically(path, write)
    assert path.read_bytes() == b"a" * 1000 + b"b" * 1000
    assert [p.name for p in tmp_path.iterdir()] == ["last.pt"]  # no temporary file left


def _child_blocks_sigterm() -> bool:
    """Whether a process forked now starts with SIGTERM blocked (told through a pipe)."""
    read, write = os.pipe()
    pid = os.fork()
    if pid == 0:
        os.write(write, b"1" if signal.SIGTERM in signal.pthread_sigmask(signal.SIG_BLOCK, []) else b"0")
        os._exit(0)
    os.close(write)
    answer = os.read(read, 1)
    os.close(read)
    os.waitpid(pid, 0)
    return answer == b"1"


def test_a_process_forked_in_a_deferred_block_starts_with_the_stops_blocked():
    # A data loader's worker forked so cannot die of a stop before it sets itself to ignore them.
    with stops_deferred():
        assert _child_blocks_sigterm()
    assert not _child_blocks_sigterm()
    assert signal.SIGTERM not in signal.pthread_sigmask(signal.SIG_BLOCK, [])  # the mask is back


@pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")  # the dropped interrupt
def test_training_stops_at_the_next_step_after_a_stop_python_dropped(tmp_path, tiny_data, capsys):
    def stop_lost_after_the_first_step(event, trainer):
        if event == "step" and (trainer.epoch, trainer.step) == (0, 1):
            dropped = _StopsInItsFinaliser()
            del dropped

    trainer = start(tiny_spec(), tiny_data, tmp_path / "run", callbacks=[stop_lost_after_the_first_step])
    with stops_as_interrupts():
        with pytest.raises(Interrupted):
            trainer.fit()
    assert (trainer.epoch, trainer.step) == (0, 1)
    assert f"interrupted: saved {tmp_path / 'run' / 'checkpoints' / 'last.pt'} at epoch 1, step 1" in \
        capsys.readouterr().err
