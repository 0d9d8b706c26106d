"""Thin operators: read settings, call core through hoi_addon, report."""

from ..hoi_addon.registration import modules_registrar
from . import add_hand, add_pair, build_prior, export_fbx, import_fbx_animation, import_recording, import_scan, retarget_to_rig, show_prior, synthesize_grasp, synthesize_hand, track_hand, track_object, train_object, view_picture

register, unregister = modules_registrar((add_hand, add_pair, build_prior, export_fbx, import_fbx_animation, import_recording, import_scan, retarget_to_rig, show_prior, synthesize_grasp, synthesize_hand, track_hand, track_object, train_object, view_picture))
