"""Rewrite the commented defaults at the end of configs/designs/*.toml from the schema."""

from pathlib import Path

from tkrwear_cli.config.describe import with_commented_defaults
from tkrwear_cli.config.knee import KneeRunConfig

for f in sorted((Path(__file__).resolve().parents[1] / "configs" / "designs").glob("*.toml")):
    f.write_text(with_commented_defaults(f.read_text(), KneeRunConfig))
    print(f)
