# the whole 160-frame fist sequence (thesis figure 4.9); run from the repository's root
hoi synth-capture fist --frames 160 --seed 0 --resolution 320x240 --noise default -o sample_scenes/recordings/fist.mcap
