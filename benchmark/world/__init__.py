"""The scene's world resolved: the LED map, the poses, the modulation, the motion, the mirror images and every real-world error, drawn from the scene seed and the item's ids."""
