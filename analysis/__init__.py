"""What a run showed: the run data model and loader, the paper's table, string stability,
plots, used by `platoon report`/`compare`, the coordinator's end-of-run table and the sweep.

Imports `protocol` and `recorder.read`; never a process, a command of another package or zenoh.
"""
