"""The CLI's own error type."""


class CliError(Exception):
    """A problem with the user's input: printed as one line, exit code 2."""
