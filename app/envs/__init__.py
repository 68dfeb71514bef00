"""Env kinds: the registry of the envs qstore can build, their codecs and their importers."""
