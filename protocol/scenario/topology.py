"""Who follows whom: the rule every process agrees on (robots listen, the coordinator grants
the access control for it), so it lives beside the scenario, not in robot software."""
from __future__ import annotations


def neighbour_of(topology: str, count: int, robot_id: int) -> int | None:
    """Whose pose robot `robot_id` listens to: ring i-1 (leader: the tail N), chain i-1
    (leader: nobody), a single robot: nobody."""
    if not 1 <= robot_id <= count:
        raise ValueError(f"robot id {robot_id} is not in 1..{count}")
    if robot_id >= 2:
        return robot_id - 1
    if topology == "ring" and count >= 2:
        return count
    return None
