"""The SIL graph as processes: the launcher, process supervision, respawn, the composed layout,
the run folder and the parameters a run gives its nodes."""
