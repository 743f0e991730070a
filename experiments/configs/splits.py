"""The train/validation split of ../shared/data/sequences, by sequence (never by frame).

Every trainer (matching network, policy) trains on TRAIN only; every validation number in
the README is measured on VALIDATION only.
"""

VALIDATION = (
    "Couple", "Crossing", "DragonBaby", "Girl", "MountainBike6", "Tiger1", "Woman", "vot14_car",
)

ALL = (
    "Bird1", "Bird2", "BlurCar2", "Car1", "Coke", "Couple", "Crossing", "Deer", "Diving", "Dog",
    "DragonBaby", "Football1", "Girl", "Gym", "Human3", "Lemming", "MountainBike6", "S0310",
    "Skiing", "Surfer", "Suv", "Tiger1", "Toy", "Vase", "Woman", "ball1", "boat1", "building5",
    "snowboarding4", "vot14_car", "wakeboard10", "wakeboard7",
)

TRAIN = tuple(s for s in ALL if s not in VALIDATION)
