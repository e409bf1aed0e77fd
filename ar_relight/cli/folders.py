"""A folder of images given as a command's input: which of its files are the images.

One rule for every command that takes such a folder (``calibrate FOLDER``'s board images,
``capture FOLDER``'s bracketed photos): the folder's files whose suffix is one of
:data:`IMAGE_SUFFIXES` (any case), sorted by name; anything else in it (a list
file, a preview, a subfolder) is not an image and is left alone.
"""

from pathlib import Path

from ar_relight.core.errors import InputError

#: The image files of a folder of images.
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")


def folder_images(folder):
    """The image files of ``folder`` (str or Path), sorted by name: a list of Path.

    Raises
    ------
    InputError
        Naming the folder when it holds no image file, with the suffixes looked for.
    """
    folder = Path(folder)
    images = sorted(p for p in folder.iterdir()
                    if p.suffix.lower() in IMAGE_SUFFIXES and p.is_file())
    if not images:
        raise InputError(folder, f"no images ({', '.join(IMAGE_SUFFIXES)}) in this folder")
    return images
