"""The bundled scenario files, shipped as package data so a plain `pip install` has them.

Read them with `importlib.resources.files("platoon_sim.scenarios")`; `coordinator.scenarios` does.
"""
