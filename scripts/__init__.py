"""The scripts, installed as the package ``cartpole_scripts`` for their console commands
(scripts/commands.py). Each runs as ``python scripts/NAME.py`` too."""
