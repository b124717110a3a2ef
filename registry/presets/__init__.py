"""Named pipeline presets (TOML package data); see docs/config.md."""
