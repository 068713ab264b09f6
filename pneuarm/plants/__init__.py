"""Plants: one domain per folder (code, MJCF, README with the source of every number), the kernel."""
