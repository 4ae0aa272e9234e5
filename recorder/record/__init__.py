"""Writing: the recorder process, the MCAP writer, completeness (what a run should have sent)."""
