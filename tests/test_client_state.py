"""A client's saved learner states: a round starts from the newest state made before it, and a client keeps
only what a rerun of its last round needs."""

from __future__ import annotations

from hypothesis import given, settings
from hypothesis import strategies as st

from common.runs.client_state import ClientStateFiles, SavedState, state_for_round, states_to_keep


def payload(made_in_round: int) -> bytes:
    return f"state of round {made_in_round}".encode()


def test_a_round_run_again_starts_from_the_state_before_its_first_try(tmp_path):
    files = ClientStateFiles(tmp_path, "site-a")
    assert files.load(1) is None
    files.save(1, payload(1))
    files.save(4, payload(4))  # sampled in rounds 1 and 4
    assert files.load(5)[1] == payload(4)  # the next round
    assert files.load(4) == (files.path(1), payload(1))  # round 4 again: the server resumed after round 3
    assert sorted(files.saved_rounds()) == [1, 4]
    files.committed(4)
    assert sorted(files.saved_rounds()) == [4]


def test_saving_a_round_again_drops_the_states_after_it(tmp_path):
    files = ClientStateFiles(tmp_path, "site-a")
    for made in (1, 2, 3):
        files.save(made, payload(made))
    files.save(2, b"round 2, run again")  # a server restored to an older checkpoint, after round 1
    assert files.load(3)[1] == b"round 2, run again"
    assert sorted(files.saved_rounds()) == [2]  # round 1's state went when round 3 was saved


def test_a_file_without_its_round_is_older_than_any_with_one(tmp_path):
    (tmp_path / "site-a.pt").write_bytes(b"written by an older version")
    (tmp_path / "site-ab.round-9.pt").write_bytes(b"another client's")
    files = ClientStateFiles(tmp_path, "site-a")
    assert files.load(7)[1] == b"written by an older version"
    files.save(7, payload(7))
    files.save(8, payload(8))
    assert sorted(files.saved_rounds()) == [7, 8]
    assert (tmp_path / "site-ab.round-9.pt").is_file()


def test_a_name_with_glob_characters_finds_only_its_own_files(tmp_path):
    (tmp_path / "siteX.round-1.pt").write_bytes(b"not mine")
    files = ClientStateFiles(tmp_path, "site[X]")
    files.save(2, payload(2))
    assert files.saved_rounds() == {2: files.path(2)}


@settings(max_examples=200, deadline=None)
@given(st.lists(st.integers(1, 30), min_size=1, max_size=12), st.integers(1, 31))
def test_keeping_two_states_answers_every_round_as_keeping_all_would(rounds, asked):
    """Whatever rounds a client was sampled in (each round at most once, in order), the two states it keeps
    answer the next round and a rerun of its last one as its whole history would."""
    history = [SavedState(made, payload(made)) for made in sorted(set(rounds))]
    kept: list[SavedState] = []
    for state in history:
        kept = states_to_keep(kept, state)
    last = history[-1].made_in_round
    for server_round in (last, last + 1, max(asked, last)):
        assert state_for_round(kept, server_round) == state_for_round(history, server_round)
