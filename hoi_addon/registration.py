"""Registering the add-on's modules in order (and unregistering them in reverse)."""


def modules_registrar(modules):
    """(register, unregister) calling each module's own in order, and in reverse to unregister."""

    def register():
        for module in modules:
            module.register()

    def unregister():
        for module in reversed(modules):
            module.unregister()

    return register, unregister
