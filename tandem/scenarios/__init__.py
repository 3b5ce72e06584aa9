"""The scenarios Tandem ships (TOML data, not code): commands take them by name, e.g. `tandem plan assembly`."""
