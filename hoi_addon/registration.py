"""Registering the add-on's modules in order (and unregistering them in reverse), and their app handlers."""


def modules_registrar(modules):
    """(register, unregister) calling each module's own in order, and in reverse to unregister."""

    def register():
        for module in modules:
            module.register()

    def unregister():
        for module in reversed(modules):
            module.unregister()

    return register, unregister


def add_handlers(pairs) -> None:
    """Append every ``(handler list, function)`` of ``pairs`` (e.g. ``bpy.app.handlers.load_pre``) once."""
    for handlers, fn in pairs:
        if fn not in handlers:
            handlers.append(fn)


def remove_handlers(pairs) -> None:
    """Remove every ``(handler list, function)`` of ``pairs``, however often it was added."""
    for handlers, fn in pairs:
        while fn in handlers:
            handlers.remove(fn)
