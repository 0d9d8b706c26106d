# approach, grasp the big (blue) cup's handle, lift, put back, release (figure 4.15); run from the repository's root
hoi synth-capture cup --frames 180 --seed 0 --resolution 320x240 --noise default --cup cup_big --color blue -o sample_scenes/recordings/cup.mcap
