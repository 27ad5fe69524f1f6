"""The key grammar every process reads: an agent's id in its keys and tokens, a host's set of
ids (``0-9,20``), and what names neither."""

import pytest
from hypothesis import given
from hypothesis import strategies as hs

from fleetform.bus import keys
from fleetform.bus.messages import SensorBatch, State, message_type


@given(hs.sets(hs.integers(0, 9999), min_size=1, max_size=60))
def test_a_set_of_ids_has_one_canonical_spec_that_reads_back(ids):
    spec = keys.ids_spec(ids)
    assert keys.parse_ids(spec) == sorted(ids)
    assert keys.is_ids_spec(spec)


@pytest.mark.parametrize("part,want", [("0", 0), ("7", 7), ("120", 120)])
def test_an_agent_id_is_canonical_ascii_digits(part, want):
    assert keys.id_part(part) == want


@pytest.mark.parametrize("part", ["", "07", "00", "-1", "1-2", "\u00b2", "\u0661", "1.0",
                                  " 1", "10000", "1" * 5000])
def test_anything_else_names_no_agent(part):
    """A leading zero or a digit int() takes (Arabic-Indic) would give an agent a second
    key; one int() refuses (superscript, or more than 4300 digits) raised ValueError where
    keys are read; above 9999 is no agent's id."""
    assert keys.id_part(part) is None


@pytest.mark.parametrize("key,want", [
    ("fleet/3/state", 3), ("fleet/alive/agent/12", 12), ("fleet/alive/agent/0", 0),
    ("fleet/01/cmd", None), ("fleet/alive/agent/\u00b2", None),
    ("fleet/alive/agent/\u0661", None), ("fleet/topology", None), ("sim/status", None),
    # more parts than an agent's key or token has: nobody's (the hostile flood's tokens)
    ("fleet/alive/agent/" + "x/" * 1000 + "1", None), ("fleet/alive/agent/x/1", None),
    ("fleet/alive/agent/1/x", None), ("fleet/1/state/state", None), ("fleet/x/1", None),
    ("fleet/alive/host/2", None), ("fleet/alive/simd", None), ("x/fleet/1/state", None),
])
def test_id_of_reads_only_canonical_ids(key, want):
    assert keys.id_of(key) == want


def test_id_of_under_a_prefix_reads_the_key_below_it():
    assert keys.id_of("replay/fleet/alive/agent/4", "replay/") == 4
    assert keys.id_of("replay/fleet/2/view", "replay/") == 2
    assert keys.id_of("fleet/alive/agent/4", "replay/") is None


@pytest.mark.parametrize("spec", ["\u00b2", "\u0661", "1-\u00b2", "x", "", "1,,2", "3-1",
                                  "1-", "0-10000", "1" * 5000, "0-" + "9" * 5000])
def test_a_bad_id_list_is_one_line(spec):
    with pytest.raises(ValueError, match=r"agent ids are ranges|bad id range|out of range"
                       ) as exc:
        keys.parse_ids(spec)
    assert "\n" not in str(exc.value) and len(str(exc.value)) < 100


def test_an_id_past_the_last_is_said_to_be_out_of_range():
    with pytest.raises(ValueError, match=r"^agent id '10000' is out of range \(ids 0..9999\)$"):
        keys.parse_ids("10000")
    with pytest.raises(ValueError, match=r"^bad id range '9990-10000' \(ids 0..9999"):
        keys.parse_ids("9990-10000")


@pytest.mark.parametrize("spec", ["0-9,5", "3,3", "0-4,2-6"])
def test_an_id_named_twice_is_one_line(spec):
    with pytest.raises(ValueError, match=r"agent id \d+ named twice") as exc:
        keys.parse_ids(spec)
    assert "\n" not in str(exc.value)
    assert not keys.is_ids_spec(spec) and keys.host_ids(spec) is None


def test_only_canonical_keys_carry_messages():
    assert message_type("fleet/1/state") is State
    assert message_type("fleet/0-9/sensor") is SensorBatch
    for key in ("fleet/01/state", "fleet/\u0661/state", "fleet/1-1/sensor",
                "fleet/0-01/sensor", "fleet/9,0/sensor"):
        assert message_type(key) is None, key


def test_a_state_is_its_agents_only_on_its_own_keys():
    assert keys.is_own_state_key("fleet/3/state", 3)
    assert keys.is_own_state_key("fleet/3/view", 3)
    assert keys.is_own_state_key("replay/fleet/3/view", 3, "replay/")
    for key, i, prefix in (("fleet/3/view", 1, ""), ("fleet/03/view", 3, ""),
                           ("fleet/3/cmd", 3, ""), ("fleet/3/view", 3, "replay/"),
                           ("other/fleet/3/view", 3, "replay/")):
        assert not keys.is_own_state_key(key, i, prefix), (key, i, prefix)


def test_a_claim_names_its_role_and_instance_only_in_its_own_grammar():
    mine = keys.claim_instance(1_766_000_000_000_000_000, "a1b2")
    assert mine == "01766000000000000000-a1b2"
    assert keys.claim_of(f"fleet/alive/simd/{mine}") == ("fleet/alive/simd", mine)
    assert keys.claim_of(f"fleet/alive/agent/3/{mine}") == ("fleet/alive/agent/3", mine)
    for key in [f"fleet/alive/agent/x/{mine}", f"fleet/alive/agent/01/{mine}",
                f"fleet/alive/host/0-1/{mine}", f"fleet/alive/recorder/{mine}",
                "fleet/alive/agent/1/x", "fleet/alive/simd/1-a", f"fleet/alive/simd/{mine}-",
                f"fleet/alive/simd/{mine.upper()}x", f"fleet/3/state/{mine}"]:
        assert keys.claim_of(key) is None, key


def test_the_first_claim_keeps_the_role_then_the_smaller_zenoh_id():
    early, late = keys.claim_instance(5, "ff"), keys.claim_instance(6, "0")
    assert keys.older_claim(early, late) and not keys.older_claim(late, early)
    a, b = keys.claim_instance(5, "0a"), keys.claim_instance(5, "b")  # ids as numbers
    assert keys.older_claim(a, b) and not keys.older_claim(b, a)
    assert not keys.older_claim(a, a)
