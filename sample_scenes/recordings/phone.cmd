# the (green) clamshell phone: open with the thumb, dial, close (figure 6.13); 240 frames instead of the scenario's 300 (the same script, a little faster) to keep the samples under 10 MB; run from the repository's root
hoi synth-capture phone --frames 240 --seed 0 --resolution 320x240 --noise default --color green -o sample_scenes/recordings/phone.mcap
