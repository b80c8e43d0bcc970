"""The error every session command raises when it refuses: a sentence for the operator.

In a module of its own so that what runs the session's commands (the GUI, "Clear the table", the ROS
pick node) can catch it without importing the session.
"""

from __future__ import annotations


class SessionError(RuntimeError):
    """A command the operator gave cannot be carried out; the message says why, in plain words."""
