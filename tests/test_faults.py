"""The fault matrix: every fault the project promises to survive, what happens, and the test that checks it.

Read :data:`FAULTS` top to bottom: one row per fault, grouped by class (link, state files,
config, serial, deploy, unit, hal, world).  Each row names the fault, the expected outcome and
the test (pytest node id; a parametrized test is named without its parameters).
``test_every_row_names_a_test_that_exists`` collects the suite, so a renamed or deleted
test fails here instead of leaving the matrix behind.  ``python tests/test_faults.py``
prints the matrix as a Markdown table.  What the rows add up to is in docs/reliability.md.

Below the matrix: the fuzzing pass over state files and link datagrams (hypothesis,
bounded examples: seconds, not minutes).
"""

from __future__ import annotations

import hashlib
import json
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, NamedTuple

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

ROOT = Path(__file__).resolve().parents[1]
CLASSES = ("link", "state files", "config", "serial", "deploy", "unit", "hal", "world")


class Fault(NamedTuple):
    cls: str  # one of CLASSES
    fault: str  # what goes wrong
    outcome: str  # what the project does about it
    test: str  # the pytest node id that checks it


FAULTS: list[Fault] = [
    # -- link -------------------------------------------------------------------------------
    Fault(
        "link",
        "a captured request replayed, also after the agent restarts",
        "dropped as replayed, no reply, nothing runs",
        "tests/test_agent.py::test_wrong_key_junk_and_replays_are_dropped_and_counted_even_across_restarts",
    ),
    Fault(
        "link",
        "the counter file cannot be written (full disk) when a state-changing request arrives",
        "refused once with a signed error; 200 replays get no reply and never run, also once the disk "
        "frees and after a restart; STATUS still answered; one ERROR line",
        "tests/test_agent.py::test_a_request_refused_for_want_of_disk_is_never_executed_by_a_replay",
    ),
    Fault(
        "link",
        "a state-changing request sent to '*' or to another robot (a broadcast captured on its way)",
        "refused with a signed wrong_target error; only STATUS may go to '*'",
        "tests/test_agent.py::test_state_changing_requests_must_name_the_robot",
    ),
    Fault(
        "link",
        "the 1024-sender table filled by one key holder",
        "the lowest counter is forgotten behind a persisted floor: a new operator gets in, "
        "the forgotten sender's old requests stay dead",
        "tests/test_agent.py::test_a_full_sender_table_still_lets_a_new_operator_in_and_keeps_replays_dead",
    ),
    Fault(
        "link",
        "junk, wrong-key, truncated and bit-flipped datagrams",
        "dropped and counted by reason, never raised, no reply",
        "tests/test_link.py::test_mutated_and_random_datagrams_never_crash_and_are_counted",
    ),
    Fault(
        "link",
        "a reply larger than one datagram (STATUS with long fault messages)",
        "sent shortened (nested objects left out, named in 'shortened'), logged once, never lost",
        "tests/test_link.py::test_a_reply_too_large_for_a_datagram_is_shortened_not_lost",
    ),
    Fault(
        "link",
        "authentic datagrams with arbitrary bodies (fuzzed)",
        "answered or dropped and counted; the handler runs only for a valid, addressed command",
        "tests/test_faults.py::test_fuzzed_authentic_datagrams_through_the_real_server",
    ),
    Fault(
        "link",
        "a key file readable by group or others",
        "one line naming the mode and the chmod, exit 2",
        "tests/test_agent.py::test_a_key_file_readable_by_others_is_refused",
    ),
    Fault(
        "link",
        "a key path that is a directory",
        "one line saying so (no errno, no traceback), exit 2",
        "tests/test_agent.py::test_a_key_path_that_is_a_directory_is_one_line_exit_2",
    ),
    Fault(
        "link",
        "a key file owned by another user (agent; kobot-fleet in tests/test_fleet.py)",
        "one line naming the owner, exit 2",
        "tests/test_agent.py::test_a_key_file_owned_by_another_user_is_refused",
    ),
    Fault(
        "link",
        "kobot-fleet's counter at 2**64 - 1, or a counter file beyond it",
        "one line naming the fix (--sender, or delete the file), exit 2, nothing sent",
        "tests/test_fleet.py::test_a_counter_at_or_past_the_wire_limit_is_one_line_exit_2",
    ),
    # -- state files ------------------------------------------------------------------------
    Fault(
        "state files",
        "kill -9 at random instants while saving",
        "a loadable state every time",
        "tests/test_agent.py::test_kill_9_at_random_instants_always_leaves_a_loadable_state",
    ),
    Fault(
        "state files",
        "a truncated current state file",
        "moved aside, the previous generation loaded",
        "tests/test_agent.py::test_a_corrupt_state_file_is_moved_aside_and_the_previous_generation_loaded",
    ),
    Fault(
        "state files",
        "a current state with a valid checksum but bad values (epoch '12', 10**400, epsilon 1e308, ...)",
        "quarantined like a bad checksum, the previous generation loaded, exit 0",
        "tests/test_agent.py::test_a_checksummed_state_with_bad_values_is_quarantined_and_the_previous_loaded",
    ),
    Fault(
        "state files",
        "a state made for another action set",
        "refused, exit 1 naming the file, nothing applied",
        "tests/test_agent.py::test_a_state_for_another_action_set_is_refused",
    ),
    Fault(
        "state files",
        "every save fails for a while (full disk)",
        "never marked saved; retried with backoff; one ERROR line per episode; STATUS last_save_ok "
        "false and unsaved_s growing; saved once the disk frees",
        "tests/test_agent.py::test_a_full_disk_fails_saves_quietly_shows_in_status_and_saves_once_it_clears",
    ),
    Fault(
        "state files",
        "saves fail in two separate episodes",
        "one ERROR line per episode and one when it ends, no traceback; retries after 1, 2, 4 ... 60 s",
        "tests/test_agent.py::test_each_save_failure_episode_is_one_log_line_and_the_retries_back_off",
    ),
    Fault(
        "state files",
        "random and mutated state documents (fuzzed)",
        "a valid state or a clean refusal, never a traceback or a hang",
        "tests/test_faults.py::test_fuzzed_state_files_load_or_are_refused_cleanly",
    ),
    Fault(
        "state files",
        "a method stores NaN or infinity",
        "refused at the update (InvalidUpdate), the state unchanged",
        "tests/test_learning.py::test_a_nan_reward_is_refused_at_the_update_not_at_save_time",
    ),
    # -- hal --------------------------------------------------------------------------------
    Fault(
        "hal",
        "a backend reads NaN/inf sightings, proximity ranges and odometry",
        "dropped (or the last finite value kept) and counted in STATUS hal; never reaches the "
        "controller; logged once per kind",
        "tests/test_agent.py::test_nan_and_infinity_from_the_backend_never_reach_the_controller_and_are_counted",
    ),
    Fault(
        "hal",
        "a non-finite motion command",
        "the motors get a stop instead",
        "tests/test_finite.py::test_a_non_finite_command_never_reaches_the_motors",
    ),
    Fault(
        "hal",
        "an open-ended drive (LBA's trips: hold_until = +inf, a promise, not a motor value)",
        "reaches the motors; the guard once turned every learned trip into STOP",
        "tests/test_finite.py::test_lba_trips_through_the_real_agent_drive_the_robot",
    ),
    Fault(
        "hal",
        "an exception from the HAL",
        "motors stopped first, logged, exit 1",
        "tests/test_agent.py::test_a_hal_exception_stops_the_motors_first_and_fails",
    ),
    Fault(
        "hal",
        "solvePnP returns ok with a NaN pose (OpenCV 5.1)",
        "the detector drops and counts it; it never reaches the controller",
        "tests/test_robot_path.py::test_a_nan_pose_from_the_detector_never_reaches_the_controller",
    ),
    Fault(
        "hal",
        "a replay camera source reaches its end",
        "one warning, cam_ended in the backend's status (or it loops when camera.loop)",
        "tests/test_robot_path.py::test_a_replay_camera_that_runs_out_shows_in_the_status",
    ),
    # -- world (a robot of a world server: kobot-sim serve, docs/world-protocol.md) ------------
    Fault(
        "world",
        "a second live agent claiming a taken robot id; an agent whose tick is not the world's dt",
        "refused by the server in one line naming the slot and the holder (or both ticks), exit 2; "
        "the first robot runs on",
        "tests/test_world_agents.py::test_a_taken_id_and_a_tick_that_is_not_the_worlds_are_one_line_exit_2",
    ),
    Fault(
        "world",
        "an agent whose robot body is not the world's",
        "refused in one line naming robot.body, exit 2",
        "tests/test_world_agents.py::test_the_world_refuses_a_robot_body_that_is_not_its_own",
    ),
    Fault(
        "world",
        "a world server speaking another protocol version",
        "one line naming both versions, exit 2, before anything runs",
        "tests/test_world_agents.py::test_a_welcome_of_another_protocol_version_is_one_line_exit_2",
    ),
    Fault(
        "world",
        "mid-run: a frame of another version, garbage from the server, the server closing",
        "one ERROR line, motors stopped (a stop is the agent's last command), learning saved, exit 1",
        "tests/test_world_agents.py::test_a_world_that_breaks_mid_run_stops_the_motors_in_one_line_exit_1",
    ),
    Fault(
        "world",
        "the world server SIGKILLed or SIGTERMed under running agents",
        "every agent: one ERROR line, motors stopped, exit 1; SIGTERM: the server writes its outputs "
        "and says so in one line",
        "tests/test_world_agents.py::test_a_killed_server_and_a_sigtermed_one_end_every_agent_in_one_line",
    ),
    Fault(
        "world",
        "garbage, another version, an oversized or an unexpected message to the server",
        "an ERROR naming it, the connection closed, counted; the world goes on",
        "tests/test_world_server.py::test_garbage_unknown_versions_and_silence_are_refused_and_the_world_goes_on",
    ),
    Fault(
        "world",
        "a joined robot that sends garbage; one that sends NaN or infinite commands",
        "dropped, it stops in place; a non-finite command is a stop, counted, logged once",
        "tests/test_world_server.py::test_a_joined_robot_that_sends_garbage_is_dropped_and_stops",
    ),
    Fault(
        "world",
        "non-finite motion commands on the wire",
        "a stop instead; counted in nonfinite_commands; the robot never moves",
        "tests/test_world_server.py::test_nonfinite_commands_are_stops_and_counted",
    ),
    Fault(
        "world",
        "a robot that leaves (its process killed) in lock-step",
        "it stops in place; the world does not wait for it",
        "tests/test_world_server.py::test_a_robot_that_leaves_stops_in_place_and_lockstep_does_not_wait_for_it",
    ),
    Fault(
        "world",
        "an agent SIGKILLed in real time and restarted",
        "it rejoins its slot and loads its saved learning; no world tick waits more than one tick for it",
        "tests/test_world_agents.py::test_a_sigkilled_agent_rejoins_its_slot_with_its_learning_and_the_world_never_waits",
    ),
    Fault(
        "world",
        "a robot that does not answer in time in real time",
        "it keeps its last command; each miss counted as a late command (per robot and in total)",
        "tests/test_world_server.py::test_realtime_counts_exactly_the_frames_a_robot_did_not_answer_in_time",
    ),
    Fault(
        "world",
        "an agent waiting for its world (the first tick waits for every robot)",
        "it answers STATUS meanwhile and SIGTERM ends it at once, exit 0",
        "tests/test_world_agents.py::test_an_agent_waiting_for_the_world_answers_status_and_sigterm",
    ),
    # -- serial -----------------------------------------------------------------------------
    Fault(
        "serial",
        "the microcontroller resets or goes silent for less than hal.kobot.serial.reconnect_window_s",
        "motors stopped, reconnect and handshake, resume; STATUS hal shows the fault and its count",
        "tests/test_kobot_backend.py::test_an_mcu_reset_is_ridden_out_with_the_motors_stopped",
    ),
    Fault(
        "serial",
        "a fault outlasting the reconnect window",
        "a BackendFault: motors stopped, exit 1",
        "tests/test_kobot_backend.py::test_a_fault_outlasting_the_window_ends_in_a_backend_fault",
    ),
    Fault(
        "serial",
        "the real agent through two MCU resets, then a silence longer than the window",
        "rides out both resets, exits 1 only after the window",
        "tests/test_kobot_backend.py::test_the_agent_rides_out_mcu_resets_and_ends_only_after_the_window",
    ),
    Fault(
        "serial",
        "a microcontroller speaking another protocol version",
        "retried once a second until a v1 firmware answers, never a fast exit",
        "tests/test_kobot_backend.py::test_the_agent_waits_for_a_firmware_update_instead_of_exiting",
    ),
    Fault(
        "serial",
        "two WHEELS frames lost on the pty",
        "the 300 ms deadman never trips (WHEELS every 50 ms)",
        "tests/test_mcu_link.py::test_two_lost_wheels_frames_never_trip_the_deadman",
    ),
    Fault(
        "serial",
        "the host stops commanding",
        "wheels at zero within 300 ms and one report of the last WHEELS frame, emulator and firmware core",
        "tests/test_mcu_link.py::test_wheels_at_zero_within_300_ms_and_one_report_of_the_last_wheels_frame",
    ),
    Fault(
        "serial",
        "a burst of corrupted bytes",
        "resynchronised without a reconnect, counted",
        "tests/test_mcu_link.py::test_a_burst_of_corrupted_bytes_is_recovered_from_without_a_reconnect",
    ),
    Fault(
        "serial",
        "bad CRC, bad length, unknown type frames",
        "counted, and logged at once then at most every 10 s with a count",
        "tests/test_mcu_link.py::test_frame_faults_are_logged_at_once_then_at_most_every_fault_log_every",
    ),
    Fault(
        "serial",
        "a host that does not read",
        "the MCU never blocks (firmware core and emulator)",
        "tests/test_mcu_link.py::test_the_mcu_never_waits_for_a_host_that_does_not_read",
    ),
    # -- config -----------------------------------------------------------------------------
    Fault(
        "config",
        "a bad value or unknown key",
        "one line naming the key, exit 2",
        "tests/test_agent.py::test_bad_config_is_one_line_naming_the_key_exit_2",
    ),
    Fault(
        "config",
        "a misspelled or malformed backend key (hal.kobot.serial.prot, ticks_per_rev: lots), "
        "whichever backend is selected",
        "one line naming the key, exit 2",
        "tests/test_config.py::test_a_bad_backend_key_exits_2_naming_it_whichever_backend_runs",
    ),
    Fault(
        "config",
        "the kobot backend selected without its calibration (ticks_per_rev, floor IR)",
        "exit 2 naming each missing key; the sim backend does not need them",
        "tests/test_config.py::test_the_kobot_backend_names_missing_calibration_and_sim_does_not_need_it",
    ),
    Fault(
        "config",
        "values that crashed or hung: 400-digit floats, agent.seed=-1, hal.sim.set=[1], "
        "hal.sim.robots=100000000",
        "one line naming the key, exit 2, at once",
        "tests/test_config.py::test_config_values_that_crashed_or_hung_exit_2_naming_the_key",
    ),
    Fault(
        "config",
        "bad values in a config file",
        "one line naming the key, exit 2",
        "tests/test_config.py::test_bad_values_in_a_config_file_exit_2_naming_the_key",
    ),
    Fault(
        "config",
        "YAML bombs (nested aliases, billion laughs, recursion), 100000-deep nesting, a 10 MB scalar",
        "refused within seconds in one short line, nothing echoed at length",
        "tests/test_config.py::test_yaml_bombs_and_huge_files_are_refused_fast_in_one_short_line",
    ),
    Fault(
        "config",
        "the same bombs as a scenario or an inventory file",
        "refused the same way",
        "tests/test_config.py::test_a_bomb_as_scenario_or_inventory_is_refused_the_same_way",
    ),
    Fault(
        "config",
        "random config documents and --set values (fuzzed)",
        "a valid config or one ConfigError line, never another exception or a hang",
        "tests/test_config_fuzz.py::test_random_config_documents_load_or_fail_in_one_line",
    ),
    Fault(
        "config",
        "random --set values (fuzzed)",
        "a valid config or one ConfigError line",
        "tests/test_config_fuzz.py::test_random_set_values_load_or_fail_in_one_line",
    ),
    # -- deploy -----------------------------------------------------------------------------
    Fault(
        "deploy",
        "an inventory with a misspelled hal.kobot key, a missing ticks_per_rev, a bad value",
        "each robot named with its key before anything is copied; the dry run exits 1, "
        "a deploy marks them invalid and touches nothing",
        "tests/test_deploy.py::test_dry_run_names_every_robot_with_an_invalid_config_and_exits_non_zero",
    ),
    Fault(
        "deploy",
        "a robot asked for kobot that runs sim",
        "health check fails, the robot is rolled back",
        "tests/test_deploy.py::test_a_robot_asked_for_kobot_that_runs_sim_fails_its_health_check_and_is_rolled_back",
    ),
    Fault(
        "deploy",
        "hal.backend left out of the inventory",
        "the robot runs the kobot backend (no silent simulator)",
        "tests/test_deploy.py::test_a_robot_deployed_without_hal_backend_runs_the_kobot_backend",
    ),
    Fault(
        "deploy",
        "an inventory id of '..', '.' or '-rf' given to collect",
        "refused, nothing written outside --dest",
        "tests/test_deploy.py::test_collect_refuses_an_id_that_is_not_a_plain_folder_name",
    ),
    Fault(
        "deploy",
        "a symlink out of --dest where collect writes",
        "not followed, nothing written outside",
        "tests/test_deploy.py::test_collect_does_not_write_through_a_symlink_out_of_dest",
    ),
    Fault(
        "deploy",
        "DEST/<id>/state a symlink out of --dest (rsync --delete or scp would follow it)",
        "refused as invalid, nothing written or deleted outside",
        "tests/test_deploy.py::test_collect_does_not_write_through_a_state_symlink",
    ),
    Fault(
        "deploy",
        "collect over scp into a fresh --dest; the robot's log command failing",
        "the folder is made; a failing log command fails the row instead of writing an empty log as ok",
        "tests/test_deploy.py::test_collect_over_scp_into_a_fresh_dest_and_a_failing_log_command_fails",
    ),
    Fault(
        "deploy",
        "a RUNNING robot that does not answer STATUS (wrong key, lost datagrams)",
        "its deploy is refused with the reason unless --force",
        "tests/test_deploy.py::test_an_active_agent_that_does_not_answer_status_blocks_the_deploy_unless_forced",
    ),
    Fault(
        "deploy",
        'an install prefix containing & % " $, a space or a backslash',
        "install.sh refuses it in one line",
        "tests/test_deploy.py::test_install_sh_refuses_a_path_the_unit_would_misread",
    ),
    Fault(
        "deploy",
        "KOBOT_USER other than kobot",
        "the unit's User=, the key's and the config's owner agree",
        "tests/test_deploy.py::test_install_sh_keeps_the_service_user_key_owner_and_unit_consistent",
    ),
    # -- unit -------------------------------------------------------------------------------
    Fault(
        "unit",
        "a persistent start-time fault (crash loop)",
        "the start limit stops the restarts; the motors stay off",
        "tests/test_unit_file.py::test_a_crash_loop_hits_the_start_limit_and_leaves_the_motors_off",
    ),
    Fault(
        "unit",
        "memory or thread growth",
        "MemoryMax= and TasksMax= at >= 3x the measured agent (kobot backend, camera, learning)",
        "tests/test_unit_file.py::test_memory_and_task_limits_leave_headroom_over_the_measured_agent",
    ),
    Fault(
        "unit",
        "traffic to other ports or from outside the local networks",
        "the link's socket and peers are restricted (SocketBindAllow=, IPAddressAllow=)",
        "tests/test_unit_file.py::test_the_link_socket_and_peers_are_restricted",
    ),
    Fault(
        "unit",
        "a weakened sandbox",
        "systemd-analyze security exposure <= 2.0, verify clean",
        "tests/test_unit_file.py::test_security_exposure_at_most_2",
    ),
    Fault(
        "unit",
        "the log at --speed max",
        "at most one status line per wall second (robot time alone gave 400 lines)",
        "tests/test_agent.py::test_the_status_line_is_paced_in_wall_time_at_speed_max",
    ),
    Fault(
        "unit",
        "SIGTERM",
        "motors stopped, state saved, exit 0 within a second",
        "tests/test_agent.py::test_fleet_drives_the_agent_over_udp_and_sigterm_saves_and_exits_fast",
    ),
    Fault(
        "unit",
        "systemd's watchdog",
        "READY=1, then WATCHDOG=1 every third of WatchdogSec, STOPPING=1",
        "tests/test_agent.py::test_agent_tells_systemd_ready_and_feeds_the_watchdog",
    ),
]


def test_every_row_is_complete_and_of_a_known_class():
    for row in FAULTS:
        assert row.cls in CLASSES and row.fault and row.outcome, row
        assert row.test.startswith("tests/test_") and "::" in row.test, row


def test_every_row_names_a_test_that_exists():
    files = sorted({row.test.split("::")[0] for row in FAULTS})
    p = subprocess.run(
        [
            sys.executable,
            "-m",
            "pytest",
            "-o",
            "addopts=",
            "--collect-only",
            "-q",
            "-p",
            "no:cacheprovider",
            *files,
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    collected = {line.split("[")[0] for line in p.stdout.splitlines() if "::" in line}
    missing = [row.test for row in FAULTS if row.test not in collected]
    assert not missing, f"the fault matrix names tests that do not exist: {missing}\n{p.stdout[-2000:]}"


def markdown() -> str:
    """The matrix as a Markdown table (for docs and closing notes)."""
    lines = ["| class | fault | expected outcome | test |", "| --- | --- | --- | --- |"]
    lines += [f"| {r.cls} | {r.fault} | {r.outcome} | `{r.test.split('::')[1]}` |" for r in FAULTS]
    return "\n".join(lines)


# -- fuzzing: state files -----------------------------------------------------------------------

json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats(allow_nan=False, allow_infinity=False) | st.text(),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner, max_size=4),
    max_leaves=12,
)


def _valid_payload() -> dict[str, Any]:
    from kobot_agent.learning import LearningState
    from kobot_agent.params import ControllerParams

    state = LearningState.empty(ControllerParams(method="lba", landmark_ids=(0, 1)))
    state.learn_vector(1, 0.5, -0.25)
    state.next_epoch()
    return state.to_dict()


def _mutate(payload: dict[str, Any], edits: list[tuple[str, Any]], drops: list[str]) -> dict[str, Any]:
    out = dict(payload)
    for key, value in edits:
        out[key] = value
    for key in drops:
        out.pop(key, None)
    return out


payload_keys = st.sampled_from([*sorted(_valid_payload()), "extra"])
payloads = st.one_of(
    json_values,
    st.builds(
        _mutate,
        st.just(_valid_payload()),
        st.lists(st.tuples(payload_keys, json_values), max_size=3),
        st.lists(payload_keys, max_size=2),
    ),
)


def _envelope(payload: Any) -> bytes:
    """A state file around ``payload`` with a correct checksum (so the payload's checks are reached)."""
    canon = json.dumps(payload, sort_keys=True, separators=(",", ":"), allow_nan=False).encode("ascii")
    doc = {
        "format": "kobot-agent-state-file",
        "version": 1,
        "saved_at": "2025-05-01T12:00:00.000+00:00",
        "sha256": hashlib.sha256(canon).hexdigest(),
        "payload": payload,
    }
    return json.dumps(doc).encode()


state_files = st.one_of(
    st.binary(max_size=300),
    payloads.map(_envelope),
    st.tuples(payloads.map(_envelope), st.integers(0, 400), st.integers(1, 255)).map(
        lambda t: t[0][: t[1]] + bytes([t[2]]) + t[0][t[1] + 1 :]
    ),
)


@settings(max_examples=200, deadline=2000, suppress_health_check=[HealthCheck.too_slow])
@given(current=state_files, previous=st.none() | state_files)
def test_fuzzed_state_files_load_or_are_refused_cleanly(current: bytes, previous: bytes | None) -> None:
    from kobot_agent.learning import LearningState
    from kobot_agent.store import LoadStatus, StateStore

    with tempfile.TemporaryDirectory() as tmp:
        store = StateStore(tmp, validate=LearningState.from_dict)
        store.current.write_bytes(current)
        if previous is not None:
            store.previous.write_bytes(previous)
        t0 = time.monotonic()
        result = store.load()  # must not raise
        assert time.monotonic() - t0 < 1.0
        assert result.status in (LoadStatus.LOADED, LoadStatus.UNLOADABLE)
        if result.status is LoadStatus.LOADED:
            state = LearningState.from_dict(result.payload)  # what loads is a valid state
            assert LearningState.from_dict(json.loads(json.dumps(state.to_dict()))) == state
        else:
            assert result.moved_aside  # and what does not is moved aside, not deleted
        store.save(_valid_payload())  # a robot with a refused state learns afresh and saves
        assert store.load().status is LoadStatus.LOADED


# -- fuzzing: link datagrams through the real server --------------------------------------------

FUZZ_KEY = b"fuzz-key-0123456789abcdef0123456"
bodies = st.one_of(
    st.dictionaries(st.sampled_from(["cmd", "args", "to", "x"]), json_values, max_size=4),
    st.fixed_dictionaries(
        {
            "cmd": st.sampled_from(["START", "STOP", "STATUS", "RESET-LEARNING", "DANCE"]) | json_values,
            "to": st.sampled_from(["*", "kobot-01", "kobot-02"]) | json_values,
            "args": st.dictionaries(st.text(max_size=5), json_values, max_size=3) | json_values,
        }
    ),
)


@pytest.fixture(scope="module")
def fuzz_server(tmp_path_factory: pytest.TempPathFactory):
    from kobot_agent.link import LinkServer

    calls: list[tuple[str, dict]] = []

    def handler(command: str, args: dict) -> dict:
        calls.append((command, args))
        return {"robot_id": "kobot-01", "state": "IDLE"}

    path = tmp_path_factory.mktemp("link") / "c.json"
    with LinkServer("127.0.0.1", 0, FUZZ_KEY, path, handler, robot_id="kobot-01") as srv:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.bind(("127.0.0.1", 0))
        sock.setblocking(False)
        yield srv, sock, calls
        sock.close()


_counter = iter(range(1, 10**9))


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(body=bodies, sender=st.from_regex(r"[A-Za-z0-9._@:-]{1,12}", fullmatch=True), replay=st.booleans())
def test_fuzzed_authentic_datagrams_through_the_real_server(fuzz_server, body, sender, replay) -> None:
    from kobot_agent.link import KIND_REQUEST, STATE_CHANGING, decode_frame, encode_frame

    srv, sock, calls = fuzz_server
    try:
        data_counter = next(_counter)
        data = encode_frame(FUZZ_KEY, KIND_REQUEST, sender, data_counter, body)
    except ValueError:  # too big for one datagram: not a frame anyone can send
        return
    before_calls, before_rejected = len(calls), srv.rejected
    for _ in range(2 if replay else 1):
        sock.sendto(data, srv.address)
    deadline = time.monotonic() + 2.0
    handled = 0
    while handled < (2 if replay else 1) and time.monotonic() < deadline:
        handled += srv.poll()  # never raises
    assert handled == (2 if replay else 1)
    cmd, to, args = body.get("cmd"), body.get("to", "*"), body.get("args", {})
    valid = (
        isinstance(args, dict)
        and cmd in ("START", "STOP", "STATUS", "RESET-LEARNING")
        and (to == "kobot-01" or (to == "*" and cmd not in STATE_CHANGING))
    )
    assert len(calls) - before_calls == (1 if valid else 0)  # and never twice
    assert srv.rejected - before_rejected == (0 if valid else 1) + (1 if replay else 0)
    # An authentic fresh request with an args object and a string "to" gets exactly one signed
    # reply answering it; anything else, and the replay, none.  poll() has sent every reply
    # by now (loopback delivers at once), so whatever is not queued never will be.
    wanted = 1 if isinstance(args, dict) and isinstance(to, str) else 0
    replies, deadline = [], time.monotonic() + 2.0
    while time.monotonic() < deadline:
        try:
            replies.append(decode_frame(FUZZ_KEY, sock.recv(2048)))
        except BlockingIOError:
            if len(replies) >= wanted:
                break
            time.sleep(0.001)
    assert len(replies) == wanted
    for reply in replies:
        assert (reply.sender, reply.counter, reply.body["ok"]) == (sender, data_counter, valid)


if __name__ == "__main__":
    print(markdown())
