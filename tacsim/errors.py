"""The one exception type for bad user input (specs, configs, CLI arguments, data files)."""


class UserError(Exception):
    """Bad input. The message names the file/field/key and what is allowed; CLIs print it without a traceback."""
