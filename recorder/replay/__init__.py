"""`platoon replay`: `command` (the CLI), `player` (pacing and commands), `source` (merged files), `control` (pause/step/seek
over zenoh), `timeline` (pacing messages by their log time)."""
