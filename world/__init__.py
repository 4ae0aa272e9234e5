"""True physics of the platoon: slipping dynamics, floor friction, motors, overhead camera.

Numpy state with the substep loop compiled by numba (world/kernel.py), no I/O: the world process (elsewhere) wires these to the bus.
"""
from platoon_sim.world.camera import Camera
from platoon_sim.world.dynamics import WorldCore
from platoon_sim.world.motor import Motor, envelope_torque
from platoon_sim.world.surface import Surface

__all__ = ["Camera", "Motor", "Surface", "WorldCore", "envelope_torque"]
