"""Durable bags: SIGKILL loses nothing the recorder had checkpointed; repair reads it back.

A module of its own, with its own publisher and DDS domain (``conftest.ros_env``):
a recorder started against a publisher that still holds a SIGKILLed recorder
(until that participant's lease ends, the publisher keeps sending to it) takes the
killed one's ports, receives a few of the samples sent to it before its own match,
then the publisher starts it after the samples in between, so its bag begins with a
gap.  Measured: 2 of 60 recorders started right after a SIGKILLed one began with a
gap (of 1 to 8 samples, within its first 11), 0 of 60 after a SIGINT; CI saw it twice
in ``test_bag_durable.py``'s full-disk test, which ran next.  The middleware's
start of a volatile stream, not the recorder's: every other test's recorder starts
on a publisher that never saw a killed reader.
"""

from __future__ import annotations

import time

import pytest
import yaml
from bag_stream import consecutive, metadata, odometry_stream, recorded_stamps, start_recorder

from formation_control.bag.recovery import bag_problem, find_mcap, repair_bag

pytestmark = [pytest.mark.ros, pytest.mark.usefixtures("ros_env")]


@pytest.fixture(scope="module")
def publisher():
    yield from odometry_stream()


def test_sigkill_loses_nothing_before_the_last_checkpoint(publisher, tmp_path):
    bag = tmp_path / "bag"
    rec = start_recorder(bag, "checkpoint_period:=0.2")
    try:
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            try:
                if metadata(bag)["message_count"] >= 2000:
                    break
            except (OSError, TypeError, KeyError, yaml.YAMLError):
                pass
            time.sleep(0.05)
        else:
            pytest.fail("the recorder wrote no checkpoint with 2000 messages")
    finally:
        rec.kill()
        log, _ = rec.communicate(timeout=10)
    checkpointed = metadata(bag)["message_count"]  # the last checkpoint before the kill
    assert bag_problem(bag), "a killed recorder's bag cannot look finished"
    stamps = recorded_stamps(find_mcap(bag))
    assert len(stamps) >= checkpointed and consecutive(stamps), log
    sal = repair_bag(bag)
    assert sal.messages == len(stamps) and bag_problem(bag) is None
    assert recorded_stamps(find_mcap(bag)) == stamps
    print(f"\nSIGKILL: {checkpointed} messages checkpointed, {len(stamps)} recovered")
