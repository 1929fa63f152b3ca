"""Names that fix the model's layout: the challenge's action order, the foot spheres, the leg joints."""

ACTION_ORDER = (
    "hamstrings",
    "bifemsh",
    "glut_max",
    "iliopsoas",
    "rect_fem",
    "vasti",
    "gastroc",
    "soleus",
    "tib_ant",
)
MUSCLE_NAMES = tuple(f"{m}_{side}" for side in "rl" for m in ACTION_ORDER)  # action index order
FOOT_SPHERES = ("r_heel", "r_toe", "l_heel", "l_toe")
# The six leg coordinates, in the observation's order (rad).
LEG_JOINTS = (
    "hip_flexion_r",
    "knee_angle_r",
    "ankle_angle_r",
    "hip_flexion_l",
    "knee_angle_l",
    "ankle_angle_l",
)
