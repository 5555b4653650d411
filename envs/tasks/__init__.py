"""The tasks, one module each; `REGISTRY` maps a task's name to its `Task` class (for `envs.make`)."""
from envs.tasks.bagel_flip import BagelFlip
from envs.tasks.bill_pick import BillPick
from envs.tasks.bottle_cap import BottleCap
from envs.tasks.cube_flip import CubeFlip
from envs.tasks.door_open import DoorOpen
from envs.tasks.drawer_open import DrawerOpen
from envs.tasks.key_insertion import KeyInsertion
from envs.tasks.light_switch import LightSwitch
from envs.tasks.peg_in_cup import PegInCup, PegInCupOneDemo

REGISTRY = {"peg_in_cup": PegInCup, "peg_in_cup_one_demo": PegInCupOneDemo, "key_insertion": KeyInsertion,
            "bagel_flip": BagelFlip, "cube_flip": CubeFlip, "bottle_cap": BottleCap,
            "bill_pick": BillPick, "light_switch": LightSwitch,
            "drawer_open": DrawerOpen, "door_open": DoorOpen}
