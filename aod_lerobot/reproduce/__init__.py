"""`aod reproduce`: the paper's experiments (Tables III-VII, Figs. 7-10) as one resumable plan, and
the report that sets this project's numbers beside the paper's."""

from aod_lerobot.reproduce.profile import Profile, load_profile

__all__ = ["Profile", "load_profile"]
