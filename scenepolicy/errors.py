"""User-facing errors: the CLI prints their message as one line (exit 2) instead of a traceback.

Subclass ``UserError`` for any bad input a person can fix (a missing folder, a broken file);
the message must name the file and say what to do.
"""


class UserError(Exception):
    pass
