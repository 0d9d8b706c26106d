"""Poll checks shared by operators, with the reason shown when a button cannot run."""


def object_mode_scene(cls, context, action: str) -> bool:
    """True when there is a scene in Object Mode; otherwise set why ``action`` cannot run."""
    if context.scene is None or context.view_layer is None:
        cls.poll_message_set("no scene to import into")
        return False
    if context.mode != 'OBJECT':
        cls.poll_message_set(f"switch to Object Mode to {action}")
        return False
    return True
