"""Reading: a recording's messages and metadata, damage found and repaired, `platoon info`."""
