"""Linear relative-motion models: Clohessy-Wiltshire and Yamanaka-Ankersen state transition matrices."""
