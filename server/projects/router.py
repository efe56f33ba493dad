"""Routes: sign-in, projects, annotators."""

from __future__ import annotations

import uuid

from fastapi import APIRouter, Response, status

from server.db.models import Role
from server.deps import TOKEN_COOKIE, AdminDep, CurrentAnnotator, SessionDep, SettingsDep
from server.projects import examples, service
from server.projects.schemas import (
    AnnotatorCreate,
    AnnotatorCreated,
    AnnotatorList,
    AnnotatorRead,
    ExampleList,
    ExamplesUpdate,
    ProjectCreate,
    ProjectList,
    ProjectRead,
    ProjectUpdate,
    SignIn,
)

router = APIRouter()


@router.post("/auth/sign-in", response_model=AnnotatorRead, tags=["auth"])
def sign_in(
    body: SignIn, session: SessionDep, settings: SettingsDep, response: Response
) -> AnnotatorRead:
    """Check a token and set the session cookie the page (and its videos) use."""
    annotator = service.sign_in(session, body.token)
    response.set_cookie(
        TOKEN_COOKIE, body.token, httponly=True, samesite="strict", secure=settings.cookie_secure
    )
    return AnnotatorRead.model_validate(annotator)


@router.post("/auth/sign-out", status_code=status.HTTP_204_NO_CONTENT, tags=["auth"])
def sign_out(response: Response, _: CurrentAnnotator) -> None:
    """Clear the session cookie (needs the token, like every call but sign-in)."""
    response.delete_cookie(TOKEN_COOKIE)


@router.get("/auth/me", response_model=AnnotatorRead, tags=["auth"])
def read_me(caller: CurrentAnnotator) -> AnnotatorRead:
    """The caller's own record."""
    return AnnotatorRead.model_validate(caller)


@router.post("/projects", response_model=ProjectRead, status_code=201, tags=["projects"])
def create_project(body: ProjectCreate, session: SessionDep, _: AdminDep) -> ProjectRead:
    """Create a project (admin)."""
    return ProjectRead.model_validate(service.create_project(session, body))


@router.get("/projects", response_model=ProjectList, tags=["projects"])
def list_projects(session: SessionDep, caller: CurrentAnnotator) -> ProjectList:
    """Projects the caller may see."""
    items = [ProjectRead.model_validate(p) for p in service.visible_projects(session, caller)]
    return ProjectList(items=items, total=len(items))


@router.get("/projects/{project_id}", response_model=ProjectRead, tags=["projects"])
def read_project(
    project_id: uuid.UUID, session: SessionDep, caller: CurrentAnnotator
) -> ProjectRead:
    """One project."""
    return ProjectRead.model_validate(service.get_project(session, project_id, caller))


@router.patch("/projects/{project_id}", response_model=ProjectRead, tags=["projects"])
def update_project(
    project_id: uuid.UUID, body: ProjectUpdate, session: SessionDep, admin: AdminDep
) -> ProjectRead:
    """Change a project's guidelines (admin)."""
    project = service.get_project(session, project_id, admin)
    return ProjectRead.model_validate(service.update_project(session, project, body))


@router.get("/projects/{project_id}/examples", response_model=ExampleList, tags=["projects"])
def read_examples(
    project_id: uuid.UUID, session: SessionDep, settings: SettingsDep, caller: CurrentAnnotator
) -> ExampleList:
    """The guidelines' example pairs with their intended answers (A is shown on the left)."""
    project = service.get_project(session, project_id, caller)
    items = examples.example_reads(session, project.id, settings.video_fps)
    return ExampleList(items=items, total=len(items))


@router.put("/projects/{project_id}/examples", response_model=ExampleList, tags=["projects"])
def write_examples(
    project_id: uuid.UUID,
    body: ExamplesUpdate,
    session: SessionDep,
    settings: SettingsDep,
    admin: AdminDep,
) -> ExampleList:
    """Set the guidelines' example pairs (admin): queries of the project, never gold pairs;
    they leave the regular queue while they are examples."""
    project = service.get_project(session, project_id, admin)
    examples.set_examples(session, project, body)
    items = examples.example_reads(session, project.id, settings.video_fps)
    return ExampleList(items=items, total=len(items))


@router.post(
    "/projects/{project_id}/annotators",
    response_model=AnnotatorCreated,
    status_code=201,
    tags=["projects"],
)
def create_annotator(
    project_id: uuid.UUID, body: AnnotatorCreate, session: SessionDep, admin: AdminDep
) -> AnnotatorCreated:
    """Create an annotator of a project (admin); the response carries its token, once."""
    project = service.get_project(session, project_id, admin)
    annotator, token = service.create_annotator(session, body.name, Role.ANNOTATOR, project.id)
    return AnnotatorCreated(**AnnotatorRead.model_validate(annotator).model_dump(), token=token)


@router.get("/projects/{project_id}/annotators", response_model=AnnotatorList, tags=["projects"])
def list_annotators(project_id: uuid.UUID, session: SessionDep, admin: AdminDep) -> AnnotatorList:
    """A project's annotators (admin)."""
    project = service.get_project(session, project_id, admin)
    items = [
        AnnotatorRead.model_validate(a) for a in service.project_annotators(session, project.id)
    ]
    return AnnotatorList(items=items, total=len(items))
