base: nominal
name: dusty
description: Heavy dust film on the tube and 20-60 % of its length buried under drifted sand.
tubes:
  dust: [0.4, 0.8]
  burial: [0.2, 0.6]
rocks:
  dust: [0.5, 0.9]
