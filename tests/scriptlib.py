"""What the tests that start the repository's shell scripts share."""

DEFAULT_SIGINT = ('env', '--default-signal=INT')
"""Prefix of a script's command: SIGINT back to its default, so Ctrl-C reaches the script even
when pytest itself was started as a background job with SIGINT ignored (POSIX), which a child
inherits and bash cannot trap."""
