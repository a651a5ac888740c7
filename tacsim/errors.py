"""The one exception type for bad user input (specs, configs, CLI arguments, data files)."""


class UserError(Exception):
    """Bad input. The message names the file/field/key and what is allowed; CLIs print it without a traceback."""


class BeyondGelError(UserError):
    """A press that would drive the probe through the gel (the mechanics' validity ends there). Its own type so
    that a simulation can read it as physics (a grip on a sliver of pad cannot hold) rather than as bad input."""
