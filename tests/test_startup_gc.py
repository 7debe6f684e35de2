"""The garbage collector paused during a command's start-up comes back on."""

import gc

import pytest

from testbed import cli, startup_gc


@pytest.fixture
def collector_restored():
    yield
    startup_gc._paused = False
    gc.unfreeze()  # the objects a test froze are scanned again, as before it
    gc.enable()


def test_resume_freezes_what_the_start_up_made_and_turns_the_collector_on(collector_restored, monkeypatch):
    frozen = gc.get_freeze_count()
    startup_gc.pause()
    assert not gc.isenabled()
    made = [[i] for i in range(1000)]  # objects of the start-up
    startup_gc.resume()
    assert gc.isenabled()
    assert gc.get_freeze_count() >= frozen + len(made)
    # a second resume does nothing more (the freeze count itself may fall: frozen objects die)
    froze = []
    monkeypatch.setattr(gc, "freeze", lambda: froze.append(True))
    startup_gc.resume()
    assert not froze and gc.isenabled()


def test_resume_without_pause_leaves_the_collector_alone(collector_restored):
    frozen = gc.get_freeze_count()
    gc.disable()  # turned off by the caller, not by pause(): stays off
    startup_gc.resume()
    assert not gc.isenabled() and gc.get_freeze_count() == frozen
    gc.enable()
    startup_gc.pause()
    startup_gc.pause()  # already off: still one resume turns it on
    startup_gc.resume()
    assert gc.isenabled()


def test_every_way_out_of_the_command_line_turns_the_collector_back_on(collector_restored, capsys):
    for argv in (["--version"], ["emulate", "--list"], ["no-such-command"]):
        startup_gc.pause()
        try:
            cli.main(argv)
        except SystemExit:
            pass
        assert gc.isenabled(), argv


def test_a_start_up_that_made_very_many_objects_collects_them_instead_of_freezing(collector_restored,
                                                                                 monkeypatch):
    monkeypatch.setattr(startup_gc, "FREEZE_LIMIT", 10)
    startup_gc.pause()
    a = []
    a.append(a)  # a cycle
    del a
    for _ in range(100):
        [[1]]
    collected = []
    monkeypatch.setattr(gc, "collect", lambda *args: collected.append(args) or 0)
    startup_gc.resume()
    assert collected and gc.isenabled()
