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


def mode_and_problem(cls, context, mode_message: str, problem, modes=('OBJECT',), need_scene: bool = True) -> bool:
    """True when the context is in one of ``modes`` and ``problem(context)`` is None; otherwise set why not.

    mode_message : the reason shown outside ``modes`` (and, with ``need_scene``, without a scene);
    problem : a callable taking the context and returning the reason the operator cannot run, or None.
    """
    if (need_scene and context.scene is None) or context.mode not in modes:
        cls.poll_message_set(mode_message)
        return False
    reason = problem(context)
    if reason is not None:
        cls.poll_message_set(reason)
        return False
    return True
