"""UI only: the HOI sidebar and menu entries; draw functions, no logic."""

from ..hoi_addon.registration import modules_registrar
from . import menus, sidebar

register, unregister = modules_registrar((sidebar, menus))
