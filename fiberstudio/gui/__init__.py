"""The desktop app (PySide6 + pyvistaqt): parameter panel, live 3D view and curves."""
