"""`platoon replay`: `command` (the CLI), `source` (merged files), `control` (pause/step/seek
over zenoh), `timeline` (pacing messages by their log time)."""
