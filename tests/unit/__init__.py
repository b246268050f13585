"""Unit tests. Property tests run a fixed, derandomised set of examples, so a run on CI
is the run the developer saw (a test may still ask for more examples of its own)."""

from hypothesis import settings

settings.register_profile("amber", derandomize=True, deadline=None)
settings.load_profile("amber")
