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


def resolve(spec, attributes=None) -> list:
    """Sequence names from a command line: ``["VALIDATION"]``, ``["TRAIN"]``, ``["ALL"]``,
    ``["ATTRIBUTED"]`` (the sequences listed in the attribute CSV ``attributes``) or names
    (a name given twice counts once)."""
    spec = list(spec)
    key = spec[0].upper() if len(spec) == 1 else ""
    if key in ("VALIDATION", "TRAIN", "ALL"):
        return list(globals()[key])
    if key == "ATTRIBUTED":
        from rdt_jax import benchmark
        if attributes is None:
            raise ValueError("ATTRIBUTED needs an attribute file")
        return list(benchmark.load_attributes(attributes))
    return list(dict.fromkeys(spec))
