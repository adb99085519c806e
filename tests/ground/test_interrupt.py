"""signals_interrupt: SIGINT / SIGTERM raise Interrupted, and the flag keeps the signal when that raise is lost."""

from __future__ import annotations

import os
import signal

import pytest

from ground.cli import Interrupted, signals_interrupt


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_whose_raise_is_swallowed_is_still_raised_by_check(sig: signal.Signals) -> None:
    previous = signal.getsignal(sig)
    with signals_interrupt() as received:
        received.check()  # nothing received yet: no raise
        try:
            os.kill(os.getpid(), sig)  # the handler raises here, in this thread
        except Interrupted:
            pass  # what a callback whose exceptions Python ignores does with it
        assert received.name == sig.name
        with pytest.raises(Interrupted, match=sig.name):
            received.check()
    assert signal.getsignal(sig) is previous  # the previous handler is back


def test_a_signal_inside_a_deferred_block_is_raised_when_the_block_ends() -> None:
    done = []
    with signals_interrupt() as received:
        with pytest.raises(Interrupted, match="SIGINT"):
            with received.deferred():
                os.kill(os.getpid(), signal.SIGINT)  # the handler runs here, and does not raise
                done.append("the rest of the block")
        assert done == ["the rest of the block"] and not received.deferring
        with pytest.raises(Interrupted, match="SIGTERM"):
            os.kill(os.getpid(), signal.SIGTERM)  # outside a deferred block: raised where it lands
    with signals_interrupt() as fresh, fresh.deferred():
        pass  # nothing received: nothing raised
