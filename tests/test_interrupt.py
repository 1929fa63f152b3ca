"""A clean stop on a signal: the first SIGINT or SIGTERM is a request, a second one acts as usual."""

import signal

import pytest

from l2r_jax.training.interrupt import SIGNALS, StopOnSignal


def test_the_first_signal_asks_for_a_stop_and_the_process_goes_on(capsys):
    before = {s: signal.getsignal(s) for s in SIGNALS}
    with StopOnSignal() as stop:
        assert not stop.requested
        signal.raise_signal(signal.SIGTERM)
        assert stop.signum == signal.SIGTERM
    assert {s: signal.getsignal(s) for s in SIGNALS} == before  # handlers back on exit
    assert "SIGTERM: stopping after this epoch" in capsys.readouterr().err


@pytest.fixture
def sigint_handler():
    """Install a SIGINT handler for the test (a process started in the background, ``cmd &``,
    inherits SIGINT ignored, where Python's own handler is not installed); the old one after."""
    previous = signal.getsignal(signal.SIGINT)
    yield lambda handler: signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGINT, previous)


def test_a_second_signal_acts_as_without_the_handler(sigint_handler):
    sigint_handler(signal.default_int_handler)  # Python's own, in a process started in the foreground
    with StopOnSignal() as stop:
        signal.raise_signal(signal.SIGINT)
        assert stop.signum == signal.SIGINT
        with pytest.raises(KeyboardInterrupt):  # Python's own SIGINT handler, back in place
            signal.raise_signal(signal.SIGINT)
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


def test_a_second_signal_the_process_ignored_is_ignored_again(sigint_handler):
    sigint_handler(signal.SIG_IGN)  # as in a process started in the background
    with StopOnSignal() as stop:
        signal.raise_signal(signal.SIGINT)
        signal.raise_signal(signal.SIGINT)  # no KeyboardInterrupt; the stop asked for stands
        assert stop.signum == signal.SIGINT
        assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN
    assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN


def test_disabled_it_installs_nothing():
    before = {s: signal.getsignal(s) for s in SIGNALS}
    with StopOnSignal(enabled=False) as stop:
        assert {s: signal.getsignal(s) for s in SIGNALS} == before
    assert not stop.requested
