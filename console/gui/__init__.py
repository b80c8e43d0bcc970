"""The viser GUI over a console session: ``serve(session)`` starts it.

app.py wires the session to the panels and the 3D view (workers for commands, one drawing thread);
panels.py holds the control panels; scene_view.py the 3D scene.
"""

from console.gui.app import ConsoleGui, serve

__all__ = ["ConsoleGui", "serve"]
