"""The embedded main job (`smolmem demo`): stages, resume state and the report."""
