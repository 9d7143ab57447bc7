"""The `retarget` command line, sessions, outputs and the sample-data locator (the top layer)."""
