"""The shared friction map over moved spills (docs/results.md, "A spill the limit does not
know about"; docs/make_spill_sweep.py on a subset): once the platoon has measured a patch,
no follower slides on floor of it that a robot ahead had crossed, and the leader slides
once per patch; without the marked path (estimator.map_carry = 0) the tail does."""
from __future__ import annotations

import pytest

from tests.helpers.docs_scripts import docs_script


@pytest.fixture(scope="module")
def sweep():
    return docs_script("make_spill_sweep")


@pytest.mark.parametrize(("x_min", "x_max", "seed"), [
    (1.2, 2.6, 1),  # the bundled spill
    (0.8, 2.2, 5),  # the leader's samples straddle the far edge; robot 2 slid again here before
    (1.6, 3.0, 2),  # robot 3 slid near the far end, beyond the leader's samples
    (2.0, 3.4, 6),  # the leader slid a second time on the patch
])
def test_no_follower_slides_where_the_platoon_has_been(sweep, x_min, x_max, seed):
    rows = sweep.run(x_min, x_max, seed)
    assert rows[0]["episodes"] == 1, rows[0]  # the leader: one slide, the one that measured the patch
    assert [r["covered"] for r in rows[1:]] == [0.0, 0.0], rows


def test_without_the_marked_path_the_tail_slides_past_the_samples(sweep):
    rows = sweep.run(1.6, 3.0, 2, ("estimator.map_carry=0",))
    assert rows[2]["covered"] > 0.1 and all(a > 2.6 for a, _ in rows[2]["where"]), rows[2]
    assert rows[0]["episodes"] == 2, rows[0]
