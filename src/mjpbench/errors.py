"""The one exception type for bad user input.

Library code raises `InputError` with a message that names the file or field at fault; the CLI
turns it into a one-line `error: ...` on stderr and exit code 2, with no traceback.
"""


class InputError(ValueError):
    """Bad input from the user: a file, a field, an option value."""
