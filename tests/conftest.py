# Import probe first: it picks MuJoCo's OpenGL backend before dm_control is imported.
import probe  # noqa: F401
