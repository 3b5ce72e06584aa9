"""Reading outside input: scenario files (TOML, `extends`, `--set` overrides), synthesis output files."""
