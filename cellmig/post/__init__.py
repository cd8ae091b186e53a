"""What a run writes and shows: the recorder, provenance, figures."""
