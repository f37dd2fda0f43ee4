"""The service's routes: an ``APIRouter`` per resource, which :func:`calib.service.app.create_app` includes."""
