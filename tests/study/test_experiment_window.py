"""A participant session in the window, headless: injected keys answer the questionnaires, which round-trip
to the responses CSV; the drives are recorded with their frame timing."""

import os

os.environ["SDL_VIDEODRIVER"] = "offscreen"

import argparse  # noqa: E402

import pygame  # noqa: E402

from sharedenv.cli.experiment import ADHOC_FORM, VDL_FORM, WindowUI, add_parser  # noqa: E402
from sharedenv.cli.main import main  # noqa: E402
from sharedenv.cli.play import Devices  # noqa: E402
from sharedenv.envs.screens import Screens  # noqa: E402
from sharedenv.study.experiment import Protocol, Session, run_participant  # noqa: E402
from sharedenv.study.questionnaire import read_responses  # noqa: E402


def key(k):
    return pygame.event.Event(pygame.KEYDOWN, key=k, mod=0, unicode="", scancode=0)


def digits(values):
    return [key(getattr(pygame, f"K_{v}")) for v in values] + [key(pygame.K_RETURN)]


def test_questionnaires_answered_in_the_window_round_trip_to_the_csv(tmp_path) -> None:
    assert len(VDL_FORM) == 9 and len(ADHOC_FORM) == 4
    protocol = Protocol(conditions=("baseline", "shared"), events=1, practice=0, break_s=0.0, max_steps=3)
    session = Session(tmp_path / "s", protocol)
    pid = session.enrol()
    enter = [key(pygame.K_RETURN)]
    vdl_a, adhoc_a = (2, 1, 4, 2, 1, 5, 2, 4, 3), (7, 8, 6, 9)
    # condition B by arrows: RIGHT marks box 3, each further RIGHT / LEFT moves it, DOWN goes to the next item
    arrows, vdl_b = [], (3, 4, 2, 3, 4, 2, 3, 4, 2)
    for v in vdl_b:
        arrows += [key(pygame.K_RIGHT)] + [key(pygame.K_RIGHT if v > 3 else pygame.K_LEFT)] * abs(v - 3)
        arrows.append(key(pygame.K_DOWN))
    script = (enter                     # welcome
              + enter + enter           # block 0 instructions, "press ENTER to start"
              + digits(vdl_a) + digits(adhoc_a)
              + enter + enter           # block 1
              + arrows + [key(pygame.K_RETURN)] + digits((1, 2, 3, 4))
              + enter)                  # end
    queue = list(script)
    parser = argparse.ArgumentParser()
    add_parser(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["experiment", "p.toml", "--size", "480x270"])
    devices = Devices(args, protocol.action_mode)
    try:
        screens = Screens(devices.window.canvas, devices.window.present,
                          event_source=lambda: [queue.pop(0)] if queue else [], frame_period=0.0)
        assert run_participant(session, pid, WindowUI(devices, screens)) is True
    finally:
        devices.close()
    assert not queue
    rows = {r.condition: r for r in read_responses(session.questionnaire_path)}
    assert (rows["baseline"].vdl, rows["baseline"].adhoc) == (vdl_a, adhoc_a)
    assert (rows["shared"].vdl, rows["shared"].adhoc) == (vdl_b, (1, 2, 3, 4))
    progress = session.progress(pid)
    timing = progress["drives"]["drive:baseline:e000"]["frame_timing"]
    assert timing["frames"] == 3 and timing["period_ms"] == 50.0 and timing["late_frames"] >= 0


def test_experiment_command_plan_status_and_errors(tmp_path, capsys) -> None:
    proto = tmp_path / "p.toml"
    proto.write_text('use_case = "evasive"\ncounterbalance = "abba"\nevents = 2\n')
    assert main(["experiment", str(proto), "--plan", "4"]) == 0
    out = capsys.readouterr().out.splitlines()
    abba = "baseline(1) -> shared(1) -> shared(1) -> baseline(1)"
    baab = "shared(1) -> baseline(1) -> baseline(1) -> shared(1)"
    assert out == [f"P01: {abba}", f"P02: {baab}", f"P03: {abba}", f"P04: {baab}"]
    assert main(["experiment", str(proto), "--status", "--out", str(tmp_path / "none")]) == 2
    assert "not a session folder" in capsys.readouterr().err
    proto.write_text('use_case = "evasive"\ncounterbalance = "abba"\nevents = 3\n')
    assert main(["experiment", str(proto), "--plan", "2"]) == 2
    err = capsys.readouterr().err
    assert "p.toml" in err and "events" in err and "Traceback" not in err
