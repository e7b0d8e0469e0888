"""Integrations with other libraries: Stable-Baselines3 and sb3-contrib agents (:mod:`.sb3`)."""
