"""Reading: a recording's messages and metadata (`reader`), damage found (`integrity`) and repaired
(`recovery`), bounded decompression (`bounded`), `platoon info` (`info`)."""
