"""The one exception every sub-command raises for a user's mistake."""


class UserError(Exception):
    """A mistake of the user's (bad file, bad key): printed in one line, exit status 2."""
