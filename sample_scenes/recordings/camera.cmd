# press the button, the lens emerges after a delay, twice (figures 6.5, 6.6); run from the repository's root
hoi synth-capture camera --frames 150 --seed 0 --resolution 320x240 --noise default -o sample_scenes/recordings/camera.mcap
