"""Names that fix the model's layout: the challenge's action order and the foot spheres."""

ACTION_ORDER = (
    "hamstrings", "bifemsh", "glut_max", "iliopsoas", "rect_fem", "vasti", "gastroc", "soleus",
    "tib_ant",
)
MUSCLE_NAMES = tuple(f"{m}_{side}" for side in "rl" for m in ACTION_ORDER)  # action index order
FOOT_SPHERES = ("r_heel", "r_toe", "l_heel", "l_toe")
