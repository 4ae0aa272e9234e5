"""The zenoh-only example robot, runnable from a checkout: its code ships with the package
as `platoon_sim/coordinator/example_robot.py` (`platoon example-robot`, docs/own-robot.md),
so a pip install has it too; `platoon example-robot --source` prints it to copy.

    platoon run paper-platoon --external-robot 2          # prints the endpoint and namespace
    python examples/simple_robot.py --connect tcp/127.0.0.1:7447 --id 2 --namespace platoon
"""
import sys

from platoon_sim.coordinator.example_robot import main

if __name__ == "__main__":
    sys.exit(main())
