"""What a test that plays the attacker sends with: a session under some credential, a forged state."""
from __future__ import annotations

import zenoh

from platoon_sim.protocol.runtime.options import BusOptions
from platoon_sim.protocol.wire import codec
from platoon_sim.protocol.wire.messages import State


def attacker_session(endpoint: str, ns: str, folder, identity: str) -> zenoh.Session:
    """A client session of `identity` from the security set in `folder`."""
    return zenoh.open(BusOptions(connect=[endpoint], namespace=ns, secure=str(folder)).zenoh_config(identity))



def forged_state(step: int, dt: float = 0.01) -> bytes:
    return codec.encode(State(step=step, t=step * dt, tau_r=0.12, tau_l=-0.12, x=0.0, y=0.0, phi=0.0, v=0.0,
                              omega=0.0, tau_r_raw=0.12, tau_l_raw=-0.12, tau_limit=0.13, saturated_r=False,
                              saturated_l=False, encoder_r=0, encoder_l=0, x_e=0.0, y_e=0.0, phi_e=0.0,
                              mu_estimate=0.5))


def flood(session, namespace: str, keys, payloads, rng, *, running, limit: int, seconds: float,
          pause: float) -> int:
    """Put a random one of `payloads()` on each of `keys` (under `namespace`), round after round,
    while `running()` and within `limit` messages and `seconds`; returns how many were sent."""
    import time

    sent, deadline = 0, time.monotonic() + seconds
    while running() and sent < limit and time.monotonic() < deadline:
        batch = payloads()
        for key in keys:
            session.put(f"{namespace}/{key}", rng.choice(batch))
            sent += 1
        time.sleep(pause)
    return sent
